# WaffleIron (Puy et al.): xy, xz, yz planes, per-channel scale, head on backbone tokens.
extends: segmenter
recipe:
  model:
    depth: 48
    planes: [xy, xz, yz]
    gate: false
    layer_skip: false
    head_skip: false
  data: {max_points: 20000, drop_unlabeled: false}
  optim: {lr: 0.001}
