name: toy
dataset: semantickitti
description: Simulated spinning LiDAR (a scaled-down HDL-64E) ray-cast into procedural streets, written in SemanticKITTI format; small enough to train on a CPU in minutes. Truck and bicycle appear only in validation, so their columns are marked absent from training.
classes: [car, bicycle, motorcycle, truck, other-vehicle, person, bicyclist, motorcyclist, road, parking, sidewalk, other-ground, building, fence, vegetation, trunk, terrain, pole, traffic-sign]
parts:
  train: {sequences: ["00"], scans: 16}
  val: {sequences: ["01"], scans: 8}
crop: {min: [-50.0, -50.0, -3.0], max: [50.0, 50.0, 2.0]}
voxel_size: 0.1
range_image: {fov_up: 2.0, fov_down: -24.8}
setup: toy  # the methods' recipe for this split (methods/recipes/*.yaml)
toy:
  seed: 0
  sensor: {beams: 32, azimuth_steps: 512, fov_up: 2.0, fov_down: -24.8, max_range: 50.0}
  sequences:
    "00": {scans: 16, without: [truck, bicycle]}
    "01": {scans: 8, without: []}
