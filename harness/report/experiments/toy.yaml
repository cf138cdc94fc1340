# A small plan on the simulated toy split (no download, minutes on a CPU): the quick start's
# `harness reproduce toy`, with the CI regression's model size (variant ci).
description: toy split, 3PNet and WaffleIron with the CI regression's small model
repeats: 2
tables:
  toy:
    title: toy split, validation
    kind: runs
    split: toy
    rows:
      - {method: 3pnet, variant: ci}
      - {method: waffleiron, variant: ci}
