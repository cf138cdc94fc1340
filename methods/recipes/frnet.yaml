# FRNet (Xu et al. 2023) at the authors' SemanticKITTI configuration (Xiangxu-0103/FRNet,
# configs/frnet/frnet-semantickitti_seg.py and its _base_ files): ResNet-34 frustum
# backbone of width 128 (model.depth, model.channels; every other width is a multiple of
# it), 64 x 512 frusta, +3 / -25 degree field of view (the split's range_image), batch 4,
# AdamW at 0.01 with weight decay 0.01 and a one-cycle schedule (20 % warm-up, down to
# 0.01 / 25 / 100): optim.schedule onecycle, their OneCycleLR (a cosine up from lr / 25
# over the warm-up, then down to final_lr). Their AdamW eps (1e-6) and mixed precision
# (AMP) are the engine's business: eps 1e-8, AMP on CUDA only.
# Their schedule is 50,000 iterations (about 10.5 epochs of the 19,130 training scans):
# kitti-standard keeps it in epochs; small-data trains the harness's small-data budget of
# the other methods (45 epochs), where 50,000 iterations would be 738 passes over 271 scans.
# PandaSet (no authors' config): the same network and losses; 64 rows for the Pandar64's
# 64 lasers, 512 columns as on SemanticKITTI, the split's +15 / -25 degree field of view,
# and RangeInterpolation on 1,800 columns, the Pandar64's 0.2 degree azimuth step (their
# 2,048 is the HDL-64's). InstanceCopy copies the authors' classes that PandaSet has
# (bicycle, motorcycle, truck, other-vehicle, person, traffic-sign).
recipe:
  model: {depth: 34, channels: 128, drop_path: 0.0}
  data: {max_points: null, drop_unlabeled: false}
  optim: {lr: 0.01, weight_decay: 0.01, warmup_epochs: 9.0, final_lr: 4.0e-6, schedule: onecycle}
  train: {epochs: 45, batch_size: 4}
  # The authors train without the harness's rotate / flip / scale: their own flips, rotation,
  # scale and translation run inside FRNet's pipeline, switched by these same keys.
  augment: {rotation: true, flip: true, scale: true}
setups:
  small-data: {}
  kitti-standard:
    train: {epochs: 11}
    optim: {warmup_epochs: 2.2}
  toy:
    # The toy scans: ~10 k points from 32 beams of 512 azimuth steps; a ResNet-18 of width 16
    # on 32 x 256 frusta, interpolation on the sensor's own 512 columns. BatchNorm momentum
    # 0.1: at the authors' 0.01 the running statistics of 80 steps are still half their
    # initial values (0.99^80 = 0.45) and the model evaluates near chance (measured: 7.6
    # mIoU after 10 epochs, 16.7 after 6 at 0.1).
    model: {depth: 18, channels: 16}
    options: {height: 32, width: 256, interpolation_width: 512, bn_momentum: 0.1}
    train: {epochs: 10, batch_size: 2}
    # The CI floors (results/ci_floors.yaml) were measured under warm-up + cosine.
    optim: {lr: 0.01, warmup_epochs: 1.0, schedule: warmup-cosine}
