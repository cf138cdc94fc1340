cpu-real:
  description: "CPU recipe for the real pandaset_002 split"
  overrides:
    - model.depth=6
    - model.channels=32
    - "model.grids={polar: [32, 256], xy: [100, 100], xz: [100, 8], yz: [100, 8], range: [32, 512]}"
    - data.max_points=5000
    - train.batch_size=2
    - model.drop_path=0.0
    - train.epochs=6
    - train.num_workers=1
    - train.eval_every=100
    - optim.lr=0.01
    - optim.warmup_epochs=0.5
