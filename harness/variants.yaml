cpu-real:
  description: >-
    CPU recipe for the real pandaset_002 split (2 cores, about 2 minutes a run): depth 6,
    32 channels, coarser grids, 5,000-point training crop, batch 2, 6 epochs at learning
    rate 0.01 without DropPath, one evaluation at the end.
  overrides:
    - model.depth=6
    - model.channels=32
    - "model.grids={polar: [32, 256], xy: [100, 100], xz: [100, 8], yz: [100, 8], range: [32, 512]}"
    - model.drop_path=0.0
    - data.max_points=5000
    - train.batch_size=2
    - train.epochs=6
    - train.eval_every=100
    - train.num_workers=1
    - optim.lr=0.01
    - optim.warmup_epochs=0.5
