# PointMLP's defaults: `recipe:` for every split, `setups:` what each setup changes (a
# split names its setup). Keys are those of `harness methods show`; PointMLP reads only
# model.channels of the model and data sections, so it sets nothing else there.
recipe:
  model: {channels: 64}
  optim: {lr: 0.001, warmup_epochs: 1.0}
  train: {epochs: 20, batch_size: 4}
setups:
  small-data: {}
  kitti-standard: {options: {train_points: 40000}}
  toy:
    model: {channels: 32}
    optim: {lr: 0.01}
    train: {epochs: 5, batch_size: 2}
