name: pandaset_002-tune
dataset: pandaset
description: 'pandaset_002 for tuning: val is its tune part.'
classes:
- car
- bicycle
- motorcycle
- truck
- other-vehicle
- person
- road
- road barriers
- sidewalk
- building
- vegetation
- terrain
- background
- traffic-sign
parts:
  train:
    sequences:
    - '002'
    frames: 00-49
    scans: 48
  val:
    sequences:
    - '002'
    frames: 50-55
    scans: 6
crop:
  min:
  - -100.0
  - -100.0
  - -2.0
  max:
  - 100.0
  - 100.0
  - 10.0
voxel_size: 0.1
range_image:
  fov_up: 15.0
  fov_down: -25.0
notes:
- Made for ../shared/data/pandaset-002 (74 of the 80 frames of sequence 002; frames
  01, 02, 56-58 and 71 are absent there), hence 48 train and 19 val scans.
- 'The tuning part (frames 50-55, of the former 50-59 buffer; train and val unchanged)
  is scored only by `harness tune`: a run of the split scores val, never tune, and
  a tuning run scores tune, never val.'
- The same classes, crop box, voxel size and range-image field of view as pandaset_small.
