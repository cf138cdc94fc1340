# mIoU floors (over all classes, %) of the CI regression on the toy split
# (tests/test_regression_toy.py): each run must stay at or above its method's floor.
# Measured on 2026-12-15 (protocol version 2: DropPath seeded per rank and epoch) on the 2-core CI machine with the overrides below, seeds
# derived from base seed 0 (repeats 0 and 1); floor = lowest measured run - margin.
overrides: [model.depth=4, model.channels=16, train.epochs=6]
repeats: 2
margin: 5.0
methods:
  3pnet:
    measured: [24.1, 22.7]
    floor: 17.7
  waffleiron:
    measured: [22.8, 20.3]
    floor: 15.3
