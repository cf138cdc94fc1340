# mIoU floors (over all classes, %) of the CI regression on the toy split
# (tests/test_regression_toy.py): each run must stay at or above its method's floor.
# Measured on 2026-12-15 (after the run-set, bad-input, parity and speed work) on the 2-core CI machine with the overrides below, seeds
# derived from base seed 0 (repeats 0 and 1); floor = lowest measured run - margin.
overrides: [model.depth=4, model.channels=16, train.epochs=6]
repeats: 2
margin: 5.0
methods:
  3pnet:
    measured: [23.7, 23.1]
    floor: 18.1
  waffleiron:
    measured: [22.8, 20.3]
    floor: 15.3
