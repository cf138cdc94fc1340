# Cylinder3D (Zhu et al. 2021), the authors' SemanticKITTI configuration
# (xinge008/Cylinder3D config/semantickitti.yaml, train_cylinder_asym.py): a 480 x 360 x 32
# cylindrical grid, init_size 32 (model.channels) and four U-Net levels (model.depth):
# 55,853,366 parameters, the same as the authors' model (tests/test_voxel_models.py).
# Adam at 0.001, no schedule, no weight decay (the harness's AdamW with weight decay 0 and a
# flat schedule is Adam), batch 2, 40 epochs; CE + Lovász-softmax of weight 1 on the voxels.
recipe:
  model: {depth: 4, channels: 32, drop_path: 0.0}
  data: {max_points: null, drop_unlabeled: false}
  optim: {lr: 0.001, weight_decay: 0.0, warmup_epochs: 0.0, final_lr: 0.001, lovasz_weight: 1.0}
  train: {epochs: 40, batch_size: 2}
datasets:
  # The authors' volume (rho 0-50 m, z -4-2 m) is KITTI's: on pandaset_002 it clips 24 % of
  # the points into its edge cells (21 % above 2 m). PandaSet's, measured on pandaset_002's
  # training scans (`harness splits measure pandaset_002 --root ...`): rho up to its 99 % quantile,
  # z between its 0.5 % and 99.5 % quantiles, rounded out to whole metres; it leaves out
  # 1.2 % of the training points and 1.4 % of the validation points. The authors' grid
  # (480 x 360 x 32) is kept: cells of 0.2 m in rho and 0.32 m in z.
  pandaset:
    options: {min_volume: [0.0, -3.1415926, -2.0], max_volume: [97.0, 3.1415926, 8.0]}
setups:
  small-data: {}
  kitti-standard: {}
  toy:
    # ~10 k points a scan: a coarse grid, two levels of 4 channels, seconds an epoch on a CPU
    model: {depth: 2, channels: 4}
    options: {grid: [60, 45, 8], pooled_channels: 16}
    train: {epochs: 6, batch_size: 2}
    optim: {lr: 0.01, final_lr: 0.01}
