#!/usr/bin/env bash
# GPU check, about 10 minutes on one GPU: toy training on CUDA with mixed precision, the
# model benchmark on CUDA (ours vs official where HARNESS_OFFICIAL_* point at checkouts),
# `harness bench` at the paper's size (L = 48, C = 256), the sparse convolution backends,
# the CPU estimate of a training step's memory against the GPU's peak, and the sparse-voxel
# methods (Cylinder3D, 2DPASS baseline: toy runs, their benchmark, Cylinder3D's Tab. 7 time).
# Run from the repository root with the virtual environment active:
#     bash benchmarks/gpu_check.sh [OUT_DIR]
# Everything is written under OUT_DIR (default: results/gpu-check); timings print to stdout.
# A step that fails or runs out of its time is reported and the next one still runs, so one
# short lease gives every figure it can; the exit status is the number of failed steps.
set -uo pipefail
out="${1:-results/gpu-check}"
mkdir -p "$out"
python -c "import torch; assert torch.cuda.is_available(), 'no CUDA device'; print(torch.cuda.get_device_name(0))" || exit 1
failed=0
step() {  # step SECONDS COMMAND...: run it under a time limit, report a failure, go on
    local limit=$1
    shift
    timeout "$limit" "$@" || { echo "!! failed or over ${limit} s (status $?): $*"; failed=$((failed + 1)); }
}

echo "== 1. toy training, CUDA, AMP (train.amp=true is the default), 3PNet, 1 seed"
start=$SECONDS
step 120 harness run --method 3pnet --split toy --repeats 1 \
    --device cuda --results "$out/toy" --set train.epochs=4 --set train.eval_every=4 --quiet
echo "toy run wall $((SECONDS - start)) s (toy data generated on first use included)"
# CUDA determinism (issue 38): the same record trained again on this GPU must be identical
# (the deterministic switch: torch.use_deterministic_algorithms, cuBLAS workspace); harness
# rerun names the cells and the first epoch whose losses part where it is not.
record=$(find "$out/toy" -name record.json | head -n 1)
[ -n "$record" ] && step 120 harness rerun "$record" --results "$out/toy-rerun"

echo "== 2. model benchmark on CUDA, L = 10, C = 64 and the paper's L = 48, C = 256; FRNet and CENet at the authors' size"
step 90 python benchmarks/bench_models.py --device cuda --repeats 5 --rounds 5
step 75 python benchmarks/bench_models.py --device cuda --depth 48 --channels 256 --methods 3pnet \
    --repeats 3 --rounds 3
step 120 python benchmarks/bench_models.py --device cuda --methods frnet cenet --repeats 3 --rounds 3

echo "== 3. harness bench at the paper's size (toy scans, L = 48, C = 256; paper Tab. 7: 234 ms on an A40)"
step 45 harness bench --method 3pnet --split toy --device cuda --results "$out/bench" --scans 20 \
    --warmup 5 --set model.depth=48 --set model.channels=256 --quiet
find "$out/bench" -name '*.json' -exec cat {} + | head -40

echo "== 4. sparse convolution backends on CUDA: ours on CUDA against the CPU (float64, bitwise"
echo "   repeatable), spconv against ours where installed (pip install -e '.[sparse]'), and timings"
step 120 python -m pytest -q tests/test_sparse_conv.py -p no:cacheprovider
step 90 python benchmarks/bench_sparse.py --device cuda --threads 16
step 30 python benchmarks/bench_sparse.py --device cuda --threads 16 --dataset semantickitti --scans 1
echo "== 5. the estimate (harness methods show --estimate) against the GPU's peak allocation,"
echo "   WaffleIron at the paper's size (batch 4 x 20,000 points, L = 48, C = 256)"
step 60 python benchmarks/estimate_check.py --device cuda
echo "== 6. the sparse-voxel methods on CUDA (spconv where installed: pip install -e '.[sparse]')"
for method in cylinder3d 2dpass; do
    step 120 harness run --method "$method" --split toy --repeats 1 --device cuda \
        --results "$out/toy" --quiet
done
step 120 python benchmarks/bench_models.py --device cuda --methods cylinder3d 2dpass --repeats 3
echo "== 7. harness bench of Cylinder3D at the authors' size (paper Tab. 7: 139 ms on an A40)"
step 60 harness bench --method cylinder3d --split toy --device cuda --results "$out/bench" --scans 20 \
    --warmup 5 --set "options.grid=[480, 360, 32]" --set options.pooled_channels=256 \
    --set model.depth=4 --set model.channels=32 --quiet
exit "$failed"
