name: kitti_small
dataset: semantickitti
description: SemanticKITTI small-data setup of the 3PNet paper (Tab. 1) — train on sequence 04 only, evaluate on sequence 08.
classes: [car, bicycle, motorcycle, truck, other-vehicle, person, bicyclist, motorcyclist, road, parking, sidewalk, other-ground, building, fence, vegetation, trunk, terrain, pole, traffic-sign]
parts:
  train: {sequences: ["04"], scans: 271}
  val: {sequences: ["08"], scans: 4071}
crop: {min: [-50.0, -50.0, -3.0], max: [50.0, 50.0, 2.0]}
voxel_size: 0.1
range_image: {fov_up: 3.0, fov_down: -25.0}
