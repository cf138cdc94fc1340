# The CI regression on the toy split (tests/test_regression_toy.py): every run must pass each
# check below, and each breakage of tests/broken_harness.py must fail at least one.
# Measured on 2026-12-18 on the 2-core CI machine with the overrides below, seeds derived from
# base seed 0 (repeats 0 and 1). mIoU is the tables' (absent classes counting 0).
overrides: [model.depth=4, model.channels=16, train.epochs=6]
repeats: 2
# The toy simulator draws no bicyclist, motorcycle, motorcyclist, other-ground or
# other-vehicle (harness/data/toy.py, RAW), and its training sequence none of truck and
# bicycle (splits/toy.yaml): exactly these seven classes have no training point.
absent_from_train: [bicycle, bicyclist, motorcycle, motorcyclist, other-ground, other-vehicle, truck]
# floor = lowest measured run - 2.5 (the seeds spread 1.4 and 2.5; the backbone removed: 14.8);
# ceiling = highest measured run + ceiling_margin (a scoring that flatters fails too).
ceiling_margin: 5.0
# IoU (%) a class absent from training may reach by chance (measured: 0.0 for all seven).
absent_class_iou_limit: 1.0
methods:
  3pnet:
    measured: [24.1, 22.7]
    floor: 20.2
    first_epoch_loss: [3.656, 3.624]
  waffleiron:
    measured: [22.8, 20.3]
    floor: 17.8
    first_epoch_loss: [3.666, 3.760]
  frnet:
    # Its own size: the toy recipe's ResNet-18 of width 16 on 32 x 256 frusta (depth 4 is no
    # FRNet), 6 epochs. Measured 2026-12-18 on the 2-core machine, branch frnet (about 45 s a
    # run under load). Its loss is the authors' sum: point CE + four frustum heads of
    # CE + 1.5 Lovász + boundary.
    overrides: [train.epochs=6]
    measured: [12.8, 12.2]
    floor: 9.7
    first_epoch_loss: [23.621, 23.137]
    # lowest measured: road 74.6, car 67.6, building 40.6. Its building IoU spreads widely
    # over seeds and machines: 24.2-57.0 over 4 seeds on 2026-12-24 (harness run --method
    # frnet --split toy --repeats 4 --set train.epochs=6, before and after that day's
    # changes alike), 29.9 for repeat 1 in CI, so its floor sits below that spread.
    class_floors: {road: 65.0, car: 55.0, building: 20.0}
  # CENet at its toy recipe (32 x 512 image) with the overrides above, measured 2026-12-18 on
  # the final code. Its loss is its own (weighted cross-entropy + 1.5 Lovász + boundary over
  # four heads), hence the first epoch's larger value; its own class floors, at the margins
  # of the shared ones below the lowest measured run (road 66.2, car 76.7, building 50.5).
  cenet:
    # Measured in one stage at 32 x 512; the authors' three stages (the default since issue
    # 36.5) give 11.9 and 9.5 (repeats 0, 1) in these 48 steps, the last stage 9 steps at 32 x 512.
    overrides: [model.depth=4, model.channels=16, train.epochs=6, options.stages=one]
    measured: [19.0, 18.5]
    floor: 16.0
    first_epoch_loss: [20.624, 20.777]
    class_floors: {road: 55.0, car: 64.0, building: 39.5}
# The mean training loss of epoch 1 (cross-entropy + Lovász-softmax) within this of the
# measured range: without the Lovász term it is about 2.7.
first_epoch_loss_tolerance: 0.3
# Per-class IoU floors of the three classes every run learns (lowest measured: road 86.1,
# car 72.5, building 46.0).
class_floors: {road: 75.0, car: 60.0, building: 35.0}
# The sparse-voxel methods at their recipes' toy setup (no overrides: their own sizes, on the
# harness's sparse backend), repeat 0 in CI (tests/test_regression_toy.py); measured on
# 2026-12-18 on the 2-core machine, repeats 0 and 1 from base seed 0. A run takes about 40 s
# of CPU (Cylinder3D: 2 levels of 4 channels on a 60 x 45 x 8 grid; 2DPASS: 3 blocks of 16).
voxel_methods:
  repeats: 1
  methods:
    cylinder3d:
      measured: [16.4, 22.7]
      floor: 13.9
      first_epoch_loss: [2.917, 2.911]
    2dpass:
      measured: [11.5, 11.1]
      floor: 8.6
      first_epoch_loss: [2.502, 2.554]
  # lowest measured: road 64.8, car 61.4, building 41.0
  class_floors: {road: 55.0, car: 50.0, building: 30.0}
  first_epoch_loss_tolerance: 0.3
