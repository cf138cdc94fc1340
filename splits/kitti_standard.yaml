name: kitti_standard
dataset: semantickitti
description: SemanticKITTI standard setup (Tab. 3) — train on 00-07, 09, 10, validate on 08; sequences 11-21 are the unlabelled test set of the official server.
classes: [car, bicycle, motorcycle, truck, other-vehicle, person, bicyclist, motorcyclist, road, parking, sidewalk, other-ground, building, fence, vegetation, trunk, terrain, pole, traffic-sign]
parts:
  train: {sequences: ["00", "01", "02", "03", "04", "05", "06", "07", "09", "10"], scans: 19130}
  val: {sequences: ["08"], scans: 4071}
  test: {sequences: ["11", "12", "13", "14", "15", "16", "17", "18", "19", "20", "21"], labelled: false}
crop: {min: [-50.0, -50.0, -3.0], max: [50.0, 50.0, 2.0]}
voxel_size: 0.1
range_image: {fov_up: 3.0, fov_down: -25.0}
setup: kitti-standard  # the methods' recipe for this split (methods/recipes/*.yaml)
