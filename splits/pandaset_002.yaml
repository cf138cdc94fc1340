name: pandaset_002
dataset: pandaset
description: "One real 8-second PandaSet sequence (002, Pandar64 only): train on frames 00-49, validate on frames 60-79, frames 50-55 a tuning part (harness tune chooses learning rates there, never on val), 56-59 left out as a temporal buffer. Consecutive frames overlap heavily, so this measures whether the real-data path learns, not how a method generalises."
classes: [car, bicycle, motorcycle, truck, other-vehicle, person, road, road barriers, sidewalk, building, vegetation, terrain, background, traffic-sign]
parts:
  train: {sequences: ["002"], frames: "00-49", scans: 48}
  val: {sequences: ["002"], frames: "60-79", scans: 19}
  tune: {sequences: ["002"], frames: "50-55", scans: 6}
crop: {min: [-100.0, -100.0, -2.0], max: [100.0, 100.0, 10.0]}
voxel_size: 0.1
range_image: {fov_up: 15.0, fov_down: -25.0}
notes:
  - Made for ../shared/data/pandaset-002 (74 of the 80 frames of sequence 002; frames 01, 02, 56-58 and 71 are absent there), hence 48 train and 19 val scans.
  - "The tuning part (frames 50-55, of the former 50-59 buffer; train and val unchanged) is scored only by `harness tune`: a run of the split scores val, never tune, and a tuning run scores tune, never val."
  - The same classes, crop box, voxel size and range-image field of view as pandaset_small.
