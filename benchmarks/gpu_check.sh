#!/usr/bin/env bash
# GPU check, about 5 minutes on one GPU: toy training on CUDA with mixed precision, the
# model benchmark on CUDA (ours vs official where HARNESS_OFFICIAL_* point at checkouts),
# and `harness bench` at the paper's size (L = 48, C = 256).
# Run from the repository root with the virtual environment active:
#     bash benchmarks/gpu_check.sh [OUT_DIR]
# Everything is written under OUT_DIR (default: results/gpu-check); timings print to stdout.
set -euo pipefail
out="${1:-results/gpu-check}"
mkdir -p "$out"
python -c "import torch; assert torch.cuda.is_available(), 'no CUDA device'; print(torch.cuda.get_device_name(0))"

echo "== 1. toy training, CUDA, AMP (train.amp=true is the default), 3PNet, 1 seed"
/usr/bin/time -f "toy run wall %e s" timeout 150 harness run --method 3pnet --split toy --repeats 1 \
    --device cuda --results "$out/toy" --set train.epochs=4 --set train.eval_every=4 --quiet

echo "== 2. model benchmark on CUDA, L = 10, C = 64 and the paper's L = 48, C = 256"
timeout 60 python benchmarks/bench_models.py --device cuda --repeats 5 --rounds 5
timeout 90 python benchmarks/bench_models.py --device cuda --depth 48 --channels 256 --methods 3pnet \
    --repeats 3 --rounds 3

echo "== 3. harness bench at the paper's size (toy scans, L = 48, C = 256; paper Tab. 7: 234 ms on an A40)"
timeout 60 harness bench --method 3pnet --split toy --device cuda --results "$out/bench" --scans 20 \
    --warmup 5 --set model.depth=48 --set model.channels=256 --quiet
cat "$out"/bench/*/*.json 2>/dev/null | head -40 || true
