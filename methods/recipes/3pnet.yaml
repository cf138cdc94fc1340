# 3PNet (Mosco et al.): five point-plane projections, swish gate, layer skip (SPEC section 3).
extends: segmenter
recipe:
  model:
    depth: 50
    planes: [polar, xy, xz, yz, range]
    gate: true
    layer_skip: true
    head_skip: true
  data: {max_points: 200000, drop_unlabeled: true}
  optim: {lr: 0.002}
