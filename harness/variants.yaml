# Named variants: `harness run --variant NAME` applies NAME's overrides first, then any --set
# on top, and records NAME. Each override is exactly what --set accepts. A run without
# --variant whose configuration differs from the method's defaults exactly as one entry's
# does is given that entry's name (otherwise a name spelt from the changed keys). An entry's
# `methods` names the methods it is written for (absent: every method); another is refused.
# A family (`family: {method: variant}`, optionally `budget: steps=N[,batch=B]`) is one name
# for each method's own variant of this file, and the budget all of them train for.
no-gate:
  description: 3PNet without the swish gate (WaffleIron's per-channel scale instead)
  overrides: [model.gate=false]
no-layer-skip:
  description: 3PNet without the skip from layer l - P on the same plane
  overrides: [model.layer_skip=false]
no-polar:
  description: 3PNet without the polar plane (Tab. 5, fourth row)
  overrides: ["model.planes=xy,xz,yz,range"]
no-gate-polar:
  description: 3PNet with the layer skip only (Tab. 5, third row)
  overrides: [model.gate=false, "model.planes=xy,xz,yz,range"]
no-skip-polar:
  description: 3PNet with the swish gate only (Tab. 5, second row)
  overrides: [model.layer_skip=false, "model.planes=xy,xz,yz,range"]
no-gate-skip-polar:
  description: 3PNet with none of its three changes (Tab. 5, first row)
  overrides: [model.gate=false, model.layer_skip=false, "model.planes=xy,xz,yz,range"]
sensor-rows:
  description: >-
    range-image elevation from the split's sensor height (PandaSet: 1.5 m above the pose's
    origin) instead of the scan frame's origin as the authors' code measures it
  overrides: [model.range_origin=sensor]
cutmix:
  description: plain Instance CutMix (instances pasted anywhere on the ground)
  overrides: [augment.instance_cutmix=true, augment.geometry_aware=false]
ga-cutmix:
  description: geometry-aware Instance CutMix, the paper's "+ CutMix" rows
  overrides: [augment.instance_cutmix=true, augment.geometry_aware=true]
full-pc:
  description: every point of a training scan (no crop to max_points), Tab. 6 "Full PC"
  overrides: [data.max_points=null]
full-pc-cutmix:
  description: full point clouds with plain Instance CutMix (Tab. 6)
  overrides: [data.max_points=null, augment.instance_cutmix=true, augment.geometry_aware=false]
full-pc-ga-cutmix:
  description: full point clouds with geometry-aware Instance CutMix (Tab. 6)
  overrides: [data.max_points=null, augment.instance_cutmix=true, augment.geometry_aware=true]
ci:
  description: the CI regression's small model on the toy split (results/ci_floors.yaml)
  methods: [3pnet, 3pnet-official, waffleiron, waffleiron-official, waffleandrange, waffleandrange-official]
  overrides: [model.depth=4, model.channels=16, train.epochs=6]
cpu-real:
  description: >-
    CPU recipe for the real pandaset_002 split (2 cores, about 2 minutes a run): depth 6,
    32 channels, coarser grids, 5,000-point training crop, batch 2, 6 epochs at learning
    rate 0.01 without DropPath, one evaluation at the end.
  methods: [3pnet, 3pnet-official, waffleiron, waffleiron-official, waffleandrange, waffleandrange-official]
  overrides:
    - model.depth=6
    - model.channels=32
    - "model.grids={polar: [32, 256], xy: [100, 100], xz: [100, 8], yz: [100, 8], range: [32, 512]}"
    - model.drop_path=0.0
    - data.max_points=5000
    - train.batch_size=2
    - train.epochs=6
    - train.num_workers=1
    - optim.lr=0.01
    - optim.warmup_epochs=0.5
cpu-cylinder3d:
  description: >-
    CPU recipe of cylinder3d for the real pandaset_002 split (2 cores, under a minute a run
    on the harness's sparse backend): two U-Net levels of 8 channels on a 120 x 90 x 16
    cylindrical grid, a 32-channel point MLP output, one epoch of batch 2 at a flat 0.01.
  methods: [cylinder3d, cylinder3d-official]
  overrides:
    - model.depth=2
    - model.channels=8
    - "options.grid=[120, 90, 16]"
    - options.pooled_channels=32
    - train.batch_size=2
    - train.epochs=1
    - train.num_workers=1
    - optim.lr=0.01
    - optim.final_lr=0.01
cpu-2dpass:
  description: >-
    CPU recipe of 2dpass for the real pandaset_002 split (2 cores, under a minute a run on
    the harness's sparse backend): 0.2 m voxels, three point-voxel blocks of 16 channels,
    one epoch of batch 2, AdamW at 0.01.
  methods: [2dpass, 2dpass-official]
  overrides:
    - model.depth=3
    - model.channels=16
    - "options.grid=[500, 500, 30]"
    - train.batch_size=2
    - train.epochs=1
    - train.num_workers=1
    - optim.optimizer=adamw
    - optim.nesterov=false
    - optim.lr=0.01
cpu-real-frnet:
  description: >-
    FRNet's CPU recipe for the real pandaset_002 split (2 cores, about as long a run as
    cpu-real's): ResNet-18 of width 16 on 32 x 256 frusta (two laser rows a frustum),
    BatchNorm momentum 0.1, 10,000 training positions a scan, batch 2, 3 epochs at
    learning rate 0.01 after a warm-up of 20 % of them (the authors' one-cycle share; the
    recipe's 9 epochs would never reach the peak), one evaluation of every point at the end.
  methods: [frnet, frnet-official]
  overrides:
    - model.depth=18
    - model.channels=16
    - options.height=32
    - options.width=256
    - options.bn_momentum=0.1
    - options.max_train_points=10000
    - train.batch_size=2
    - train.epochs=3
    - train.num_workers=1
    - optim.lr=0.01
    - optim.warmup_epochs=0.6
cpu-real-cenet:
  description: >-
    CENet's CPU recipe for the real pandaset_002 split (one core pair, about as long a run
    as cpu-real's for the others): 4 blocks of 16 channels, a 64 x 512 image (the Pandar64's
    64 rows, a quarter of the authors' columns), batch 2, 2 epochs of AdamW at 0.01 in the
    authors' three stages (64 x 128, 64 x 256, 64 x 512, 100 : 30 : 30), each stage's cycle
    warming up for 0.1 epoch (2 steps), one evaluation at the end (k-NN post-processing
    included).
  methods: [cenet, cenet-official]
  overrides:
    - model.depth=4
    - model.channels=16
    - options.width=512
    - train.batch_size=2
    - train.epochs=2
    - train.num_workers=1
    - optim.optimizer=adamw
    - optim.warmup_epochs=0.1
real-comparison:
  description: >-
    The seven methods on the real pandaset_002 split under one budget (issue 37): each
    method's own CPU variant, every one 48 optimiser steps of one scan (about 50 minutes of
    2 CPU cores for a learning-rate grid of 3, 5 seeds and a two-size curve of all seven;
    benchmarks/real_comparison.sh).
  family:
    3pnet: cpu-real
    waffleiron: cpu-real
    waffleandrange: cpu-real
    frnet: cpu-real-frnet
    cenet: cpu-real-cenet
    cylinder3d: cpu-cylinder3d
    2dpass: cpu-2dpass
  budget: steps=48,batch=1
