# CENet (Cheng et al., ICME 2022) at the authors' SemanticKITTI configuration
# (huixiancheng/CENet config/arch/senet-2048p.yml): the 64 x 2048 model, width 128,
# ResNet-34's 3, 4, 6, 3 blocks, batch 6, one warm-up epoch then a cosine from 0.01 down
# to 0.0001, weight decay 0.0001, Lovász weighted 1.5. Their image size, field of view,
# channels, normalisation, heads, loss weights, augmentation and k-NN parameters are the
# defaults of `options` (methods/rangeview/cenet.py, CENetOptions).
#
# Where the harness differs from the authors' training:
# - Optimiser: SGD with momentum 0.9 as theirs; the warm-up starts from 0 rather than from
#   0.0001. The toy setup and the CPU variant train with AdamW (a few epochs only).
# - Schedule: they train 64 x 512 for 100 epochs, then 64 x 1024 and 64 x 2048 for 30
#   epochs each, each stage from the last one's weights (kitti.sh); the harness trains the
#   64 x 2048 stage from scratch, with its 30 epochs.
# - Outputs: their 20 outputs include SemanticKITTI's "unlabeled" (options.unlabeled_output);
#   it is trained as theirs (weight 0, empty pixels on it) and never predicted.
#
# PandaSet (no configuration of the authors'): the Pandar64 has 64 beams, so the image keeps
# 64 rows, over the split's range_image field of view (+15 / -25 degrees, the sensor's
# nominal one), and the authors' 2048 columns (the Pandar64 turns 1,800 steps a sweep, so
# no azimuth step shares a column). Sensor means / spreads and class frequencies are
# measured on pandaset_002's training scans (methods/rangeview/cenet.py). In the ego frame of the
# harness's PandaSet reader about 30 % of a frame's points are the nearest of their pixel;
# the others are still scored, through their pixel (k-NN or nearest).
recipe:
  model: {depth: 16, channels: 128, drop_path: 0.0}
  data: {max_points: null, drop_unlabeled: false}  # unused: the range image keeps every point
  train: {epochs: 30, batch_size: 6}
  optim: {optimizer: sgd, momentum: 0.9, lr: 0.01, final_lr: 0.0001, warmup_epochs: 1.0,
          weight_decay: 0.0001, lovasz_weight: 1.5}
  # The authors' augmentation: rotation and y mirror (here) with translation and point
  # dropping (options); no scaling.
  augment: {rotation: true, flip: true, scale: false}
setups:
  small-data: {}
  kitti-standard: {}
  toy:
    # The toy sensor has 32 beams and 512 azimuth steps: a 32 x 512 image, a narrow network.
    model: {depth: 4, channels: 16}
    options: {height: 32, width: 512}
    train: {epochs: 10, batch_size: 2}
    optim: {optimizer: adamw, warmup_epochs: 1.0}
