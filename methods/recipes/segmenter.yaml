# The defaults the three built-in models share (SPEC sections 3-5); each method's own file
# extends this one. Keys are the sections and fields of `harness methods show`; a field not
# given keeps the harness's default (harness/config.py).
recipe:  # the paper's small-data setup
  model:
    channels: 256
    # Every plane kind has a grid, so an ablation can add or drop planes with model.planes.
    grids: {polar: [64, 1024], xy: [250, 250], xz: [250, 12], yz: [250, 12], range: [64, 1024]}
  optim: {warmup_epochs: 4.0}
setups:
  small-data: {}
  kitti-standard:
    # SPEC section 5: PolarMix and Instance CutMix (0-39 per class) in the standard setup.
    augment: {instance_cutmix: true, geometry_aware: true, cutmix_max_per_class: 40, polarmix: true}
  toy:
    # The toy scans have ~10 k points from a 32-beam sensor: coarser grids, a narrow network.
    model:
      depth: 6
      channels: 32
      grids: {polar: [32, 256], xy: [100, 100], xz: [100, 8], yz: [100, 8], range: [32, 512]}
    # Few optimiser steps on 16 scans, so smaller batches and a higher rate (measured on 2 CPU
    # cores: 3PNet about 35 and WaffleIron about 32 mIoU in 10 epochs).
    train: {epochs: 10, batch_size: 2}
    optim: {lr: 0.01, warmup_epochs: 1.0}
