# The paper's experiment plan: for every row of Tab. 1, 2, 5, 6 and 7 the harness can rerun,
# the method, split and variant (harness/variants.yaml) that reproduce it. `harness reproduce
# TABLE --root DATA` runs what is missing and renders the table; `harness tables` reads the
# same rows. `reported` names the paper's row (results/reported/paper_tables.yaml).
# Tab. 3 and 4 are scored by the benchmarks' test servers: predict them with `harness export`;
# of Tab. 3 the harness reruns CENet, the range-view baseline (methods/rangeview/cenet.py).
description: Mosco et al., 3PNet, small-data setups (SemanticKITTI sequence 04, PandaSet 3 sequences)
repeats: 5
best_of: 5  # the paper reports the best of 5 runs: the reproduction table's N
tables:
  val-semantickitti-sdata:
    title: Tab. 1, SemanticKITTI small data, validation
    kind: per_class
    split: kitti_small
    rows:
      - {reported: FRNet, method: frnet}
      - {reported: WaffleIron, method: waffleiron}
      - {reported: WaffleAndRange, method: waffleandrange}
      - {reported: 3PNet (Our), method: 3pnet}
      # The paper's "CutMix" is its geometry-aware Instance CutMix.
      - {reported: 3PNet + CutMix (Our), method: 3pnet, variant: ga-cutmix}
      - {reported: 2DPASS*, method: 2dpass}
      - {reported: Cylinder3D, method: cylinder3d}
  pandaset-smalldata:
    title: Tab. 2, PandaSet small data, validation and test halves from the same runs
    kind: per_class
    split: pandaset_small
    rows:
      - {reported: WaffleIron, method: waffleiron}
      - {reported: WaffleAndRange, method: waffleandrange}
      - {reported: 3PNet (Our), method: 3pnet}
      - {reported: Cylinder3D, method: cylinder3d}
      - {reported: 2DPASS*, method: 2dpass}
  test-semantickitti:
    title: Tab. 3, SemanticKITTI standard setup, test (official server)
    kind: per_class
    split: kitti_standard
    rows:
      - {reported: CENet, method: cenet}
  ablation-study:
    title: Tab. 5, ablation of 3PNet, SemanticKITTI small data, validation
    kind: ablation
    split: kitti_small
    rows:  # in the order of the reported rows
      - {method: 3pnet, variant: no-gate-skip-polar}
      - {method: 3pnet, variant: no-skip-polar}
      - {method: 3pnet, variant: no-gate-polar}
      - {method: 3pnet, variant: no-polar}
      - {method: 3pnet}
      - {method: 3pnet, variant: cutmix}
      - {method: 3pnet, variant: ga-cutmix}
  augmentation_comparison:
    title: Tab. 6, Instance CutMix per method, SemanticKITTI small data, validation
    kind: augmentation
    split: kitti_small
    rows:  # column: baseline, cutmix or geometry_aware of the reported row (method, full_pc)
      - {reported: WaffleIron, full_pc: false, column: baseline, method: waffleiron}
      - {reported: WaffleIron, full_pc: false, column: cutmix, method: waffleiron, variant: cutmix}
      - {reported: WaffleIron, full_pc: false, column: geometry_aware, method: waffleiron, variant: ga-cutmix}
      - {reported: WaffleIron, full_pc: true, column: baseline, method: waffleiron, variant: full-pc}
      - {reported: WaffleIron, full_pc: true, column: cutmix, method: waffleiron, variant: full-pc-cutmix}
      - {reported: WaffleIron, full_pc: true, column: geometry_aware, method: waffleiron, variant: full-pc-ga-cutmix}
      - {reported: WaffleAndRange, full_pc: false, column: baseline, method: waffleandrange}
      - {reported: WaffleAndRange, full_pc: false, column: cutmix, method: waffleandrange, variant: cutmix}
      - {reported: WaffleAndRange, full_pc: false, column: geometry_aware, method: waffleandrange, variant: ga-cutmix}
      - {reported: WaffleAndRange, full_pc: true, column: baseline, method: waffleandrange, variant: full-pc}
      - {reported: WaffleAndRange, full_pc: true, column: cutmix, method: waffleandrange, variant: full-pc-cutmix}
      - {reported: WaffleAndRange, full_pc: true, column: geometry_aware, method: waffleandrange, variant: full-pc-ga-cutmix}
      - {reported: 3PNet (Our), full_pc: true, column: baseline, method: 3pnet}
      - {reported: 3PNet (Our), full_pc: true, column: cutmix, method: 3pnet, variant: cutmix}
      - {reported: 3PNet (Our), full_pc: true, column: geometry_aware, method: 3pnet, variant: ga-cutmix}
      # The voxel methods read every point of a scan (no max_points crop): the "Full PC" rows.
      - {reported: 2DPASS, full_pc: true, column: baseline, method: 2dpass}
      - {reported: 2DPASS, full_pc: true, column: cutmix, method: 2dpass, variant: cutmix}
      - {reported: 2DPASS, full_pc: true, column: geometry_aware, method: 2dpass, variant: ga-cutmix}
      - {reported: Cylinder3D, full_pc: true, column: baseline, method: cylinder3d}
      - {reported: Cylinder3D, full_pc: true, column: cutmix, method: cylinder3d, variant: cutmix}
      - {reported: Cylinder3D, full_pc: true, column: geometry_aware, method: cylinder3d, variant: ga-cutmix}
  inference-time:
    title: Tab. 7, inference time per scan, SemanticKITTI validation scans
    kind: bench
    split: kitti_small
    rows:
      - {reported: Cylinder3D, method: cylinder3d}
      - {reported: WaffleIron, method: waffleiron}
      - {reported: 3PNet (Our), method: 3pnet}
