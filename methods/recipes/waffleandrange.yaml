# WaffleAndRange (Fusaro et al.): WaffleIron plus a range-image plane.
extends: segmenter
recipe:
  model:
    depth: 48
    planes: [xy, xz, yz, range]
    gate: false
    layer_skip: false
    head_skip: true
    # The authors' pipeline fills only the top 32 rows of its 64 x 1024 range grid, with a
    # +10 / -30 degree field of view, on every dataset (its datasets/pc_dataset.py).
    range_rows: 32
    range_fov_up: 10.0
    range_fov_down: -30.0
  data: {max_points: 20000, drop_unlabeled: false}
  optim: {lr: 0.002}
