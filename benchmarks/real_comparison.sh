#!/bin/sh
# The seven-method comparison on the real pandaset_002 split under one budget (issue 37.5):
# a learning-rate grid of 3 per method on the split's tuning part (2 seeds a point), then the main table
# (5 seeds each, the tuned rates) and a seven-method label-efficiency curve (2 sizes x 2
# draws), every run 48 optimiser steps of one scan (variant family real-comparison,
# harness/variants.yaml). About an hour of 2 CPU cores (docs/real-data.md, "One budget").
# Run from the repository root; the dataset beside the checkout as the README says.
#   sh benchmarks/real_comparison.sh            # everything, finished runs skipped
#   LOCK="flock $LOCKFILE" sh benchmarks/real_comparison.sh   # on a shared machine
set -eu
ROOT=${ROOT:-../shared/data/pandaset-002}
VARIANT=${VARIANT:-real-comparison}   # each method's CPU variant, steps=48,batch=1
GRID=${GRID:-optim.lr=0.003,0.01,0.03}
EXTEND=${EXTEND:-2}   # points past the grid's edge where a method's best lies at it
SEEDS=${SEEDS:-2}     # seeds a tuning point, chosen by their mean (one lucky seed decided less)
LOCK=${LOCK:-}
METHODS="waffleiron 3pnet waffleandrange frnet cenet cylinder3d 2dpass"
TUNED=results/pandaset_002_tuning

harness splits check pandaset_002 --root "$ROOT"
# 1. The same grid for every method, SEEDS seeds a point, scored on the tune part (frames 50-55);
#    where the best lies at an edge, up to EXTEND points past it, by the same rule for all.
for method in $METHODS; do
  $LOCK harness tune --method "$method" --split pandaset_002 --root "$ROOT" \
      --variant "$VARIANT" --grid "$GRID" --extend "$EXTEND" --seeds "$SEEDS" --results "$TUNED" --quiet
done
# 2. The main table: 5 seeds each at the tuned learning rate (each record names its tuning).
for method in $METHODS; do
  $LOCK harness run --method "$method" --split pandaset_002 --root "$ROOT" \
      --variant "$VARIANT" --tuning "$TUNED/tuning" --repeats 5 --results results/pandaset_002
done
$LOCK harness report --results results/pandaset_002 --out reports/pandaset_002 \
    --html --root "$ROOT"
# 3. The curve: all seven methods, 12 and 24 training scans, 2 draws each, the same budget.
$LOCK harness curve --split pandaset_002 --root "$ROOT" --methods $METHODS \
    --variant "$VARIANT" --tuning "$TUNED/tuning" --sizes 12 24 --draws 2 \
    --results results/pandaset_002_curve --out reports/pandaset_002_curve
