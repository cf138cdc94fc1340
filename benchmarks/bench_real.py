"""Training step and evaluation time per real scan, each method, under a recipe.

Run: python benchmarks/bench_real.py [--variant cpu-real] [--set KEY=VALUE ...] [--steps 5]
Input: the real PandaSet frames of ../shared/data/pandaset-002 through the pandaset_002
split. The recipe is the named variant's overrides (default cpu-real, from
harness/variants.yaml) with any --set on top, exactly as `harness run` resolves them.

Per method it prints, as medians after one warm-up:
- data: reading, augmenting and preprocessing one training item (what the loader does),
- step: forward + loss + backward + optimiser step on one collated training batch,
- eval: reading and preprocessing one validation scan at full resolution, and the
  model's forward on it, per scan (batches of train.batch_size scans, as at evaluation),
and the epoch and run times these imply (steps per epoch x (step + batch x data), one
evaluation of the validation part), so a run's wall time can be checked against them.
"""

from __future__ import annotations

import argparse
import statistics
import time
from importlib import resources
from pathlib import Path

import yaml

ROOT = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "pandaset-002"
METHODS = ("3pnet", "waffleiron", "waffleandrange")


def variant_overrides(name: str) -> list[str]:
    variants = yaml.safe_load((resources.files("harness") / "variants.yaml").read_text())
    if name not in variants:
        raise SystemExit(f"--variant {name}: not in harness/variants.yaml ({', '.join(variants)})")
    return list(variants[name]["overrides"])


def _median_seconds(fn, repeats: int) -> float:
    fn()  # warm-up
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return statistics.median(times)


def measure(method_name: str, overrides: list[str], steps: int, scans: int) -> dict:
    import torch

    from harness.data.dataset import EvaluationSet, TrainingSet, part_frames
    from harness.data.splits import load_split
    from harness.train.method import get_method, resolve_config

    split = load_split("pandaset_002")
    method = get_method(method_name)
    config = resolve_config(method, split, overrides)
    pipeline = method.pipeline(config, split)
    train_frames = part_frames(split, ROOT, ("train",))
    val_frames = part_frames(split, ROOT, ("val",))
    batch_size = config.train.batch_size
    train_set = TrainingSet(split, ROOT, train_frames, pipeline, config.augment, seed=0)
    eval_set = EvaluationSet(split, ROOT, val_frames[: scans * batch_size], pipeline)

    counter = iter(range(10**9))
    data = _median_seconds(lambda: train_set[0, next(counter) % len(train_set)], steps)
    batch = pipeline.collate([train_set[0, i] for i in range(batch_size)])
    torch.manual_seed(0)
    model = method.build_model(config, split)
    optimizer = torch.optim.AdamW(model.parameters(), lr=config.optim.lr)

    def step():
        model.train()
        loss = pipeline.loss(pipeline.forward(model, batch), batch)
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        optimizer.step()

    step_seconds = _median_seconds(step, steps)

    items = []
    prep = _median_seconds(lambda: items.append(eval_set[len(items) % len(eval_set)]), scans)
    groups = [items[i : i + batch_size] for i in range(0, len(items) - batch_size + 1, batch_size)]
    model.eval()

    def forward(group):
        with torch.no_grad():
            pipeline.forward(model, pipeline.collate([v for item in group for v in item.votes]))

    position = iter(range(10**9))
    forward_batch = _median_seconds(
        lambda: forward(groups[next(position) % len(groups)]), max(len(groups), 1)
    )
    steps_per_epoch = max(len(train_frames) // batch_size, 1)
    epoch = steps_per_epoch * (step_seconds + batch_size * data)
    evaluation = len(val_frames) * (prep + forward_batch / batch_size)
    return {
        "method": method_name,
        "train_points": [len(train_set[0, i]) for i in range(batch_size)],
        "eval_points": [len(item.votes[0]) for item in items[:3]],
        "parameters": sum(p.numel() for p in model.parameters()),
        "data_s": data,
        "step_s": step_seconds,
        "eval_prep_s": prep,
        "eval_forward_s": forward_batch / batch_size,
        "epoch_s": epoch,
        "eval_part_s": evaluation,
        "run_s": config.train.epochs * epoch + evaluation,
        "epochs": config.train.epochs,
    }


def main() -> None:
    from harness.cli.common import SetOnce  # each key once, as `harness run` takes --set

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--variant", default="cpu-real", help="named variant (default cpu-real)")
    parser.add_argument("--set", action=SetOnce, default=[], metavar="KEY=VALUE")
    parser.add_argument("--methods", default=",".join(METHODS))
    parser.add_argument("--steps", type=int, default=5, help="timed training steps (default 5)")
    parser.add_argument("--scans", type=int, default=2, help="timed eval batches (default 2)")
    args = parser.parse_args()
    if not ROOT.is_dir():
        raise SystemExit(f"needs the real frames at {ROOT.relative_to(ROOT.parents[2])}")
    import torch

    overrides = variant_overrides(args.variant) + args.set
    print(f"recipe: {' '.join(overrides)}; torch threads {torch.get_num_threads()}")
    print(
        f"{'method':<15} {'params':>8} {'train pts':>10} {'eval pts':>9} {'data s':>7} "
        f"{'step s':>7} {'eval prep s':>11} {'eval fwd s':>10} {'epoch s':>8} {'eval s':>7} "
        f"{'run s':>6}"
    )
    for name in args.methods.split(","):
        r = measure(name, overrides, args.steps, args.scans)
        print(
            f"{r['method']:<15} {r['parameters']:>8} {min(r['train_points']):>10} "
            f"{min(r['eval_points']):>9} {r['data_s']:>7.3f} {r['step_s']:>7.3f} "
            f"{r['eval_prep_s']:>11.3f} {r['eval_forward_s']:>10.3f} {r['epoch_s']:>8.1f} "
            f"{r['eval_part_s']:>7.1f} {r['run_s']:>6.0f}"
        )
    print("per scan: data = one training item, eval prep/fwd = one validation scan; "
          "run s = epochs x epoch s + one evaluation of the val part")  # fmt: skip


if __name__ == "__main__":
    main()
