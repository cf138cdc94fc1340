# `external`: the harness builds no model, so these sections only keep the record's schema
# whole; the user's commands (external.train_command, external.predict_command) do the work.
# No `setups:`: the same on every split.
recipe:
  model: {depth: 1, channels: 1, planes: [xy], grids: {xy: [1, 1]}, gate: false, layer_skip: false, head_skip: false, drop_path: 0.0}
  data: {max_points: null, drop_unlabeled: false}
  optim: {lr: 0.0}
