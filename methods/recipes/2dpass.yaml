# The 2DPASS LiDAR-only baseline (Yan et al. 2022; yanx27/2DPASS network/baseline.py with
# config/2DPASS-semantickitti.yaml, main.py --baseline_only): 0.1 m voxels over
# [-50, 50] x [-50, 50] x [-4, 2] m, four point-voxel blocks at scales 2, 4, 8, 16
# (model.depth) of 64 channels (model.channels): 1,933,460 parameters, the same as the
# authors' model (tests/test_voxel_models.py). Loss: class-weighted CE + 0.1 x Lovász.
# The authors train with SGD (learning rate 0.24, momentum 0.9, Nesterov, weight decay 1e-4,
# a cosine schedule to 0, warm-up only with several GPUs), batch 8, 64 epochs: the same here
# (optim.schedule 2dpass: with a warm-up its cosine would span the warm-up's steps too).
# The toy setup and the CPU variant train with AdamW (a few epochs only).
recipe:
  model: {depth: 4, channels: 64, drop_path: 0.0}
  data: {max_points: null, drop_unlabeled: false}
  optim: {optimizer: sgd, lr: 0.24, momentum: 0.9, nesterov: true, weight_decay: 0.0001,
          warmup_epochs: 0.0, final_lr: 0.0, lovasz_weight: 0.1, schedule: 2dpass}
  train: {epochs: 64, batch_size: 8}
datasets:
  semantickitti:
    # The authors' seg_labelweights (config/2DPASS-semantickitti.yaml): points per class,
    # weighted (max / count)^(1/3) in the CE. PandaSet has none of theirs: unweighted.
    options:
      class_counts: {car: 55437630, bicycle: 320797, motorcycle: 541736, truck: 2578735,
        other-vehicle: 3274484, person: 552662, bicyclist: 184064, motorcyclist: 78858,
        road: 240942562, parking: 17294618, sidewalk: 170599734, other-ground: 6369672,
        building: 230413074, fence: 101130274, vegetation: 476491114, trunk: 9833174,
        terrain: 129609852, pole: 4506626, traffic-sign: 1168181}
  # The authors' volume ([-50, 50] x [-50, 50] x [-4, 2] m) is KITTI's: on pandaset_002 it
  # leaves out 24 % of the points. PandaSet's, measured on pandaset_002's training scans
  # (`harness splits measure pandaset_002 --root ...`): a square of half-width the 99 % quantile of
  # the horizontal range (rotations turn the scan all round), z between the 0.5 % and
  # 99.5 % quantiles, rounded out to whole metres, at the authors' 0.1 m voxels; it leaves
  # out 1.1 % of the training and of the validation points (`harness splits check`).
  pandaset:
    options: {min_volume: [-97.0, -97.0, -2.0], max_volume: [97.0, 97.0, 8.0], grid: [1940, 1940, 100]}
setups:
  small-data: {}
  kitti-standard: {}
  toy:
    # ~10 k points a scan: three blocks of 16 channels, seconds an epoch on a CPU
    model: {depth: 3, channels: 16}
    train: {epochs: 6, batch_size: 2}
    optim: {optimizer: adamw, nesterov: false, lr: 0.01, warmup_epochs: 0.5,
            schedule: warmup-cosine}
