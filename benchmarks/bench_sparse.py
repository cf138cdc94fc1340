"""The sparse convolutions of the voxel methods on real scans: the harness's backend against
spconv's single-threaded CPU forward, per layer type, float32.

Input: real scans through each method's own input pipeline (Cylinder3D's cylindrical grid,
2DPASS*'s Cartesian voxels), one scan a batch, the models at the authors' sizes (the
recipes' defaults): pandaset_002's validation frames (--dataset pandaset, default root
../shared/data/pandaset-002 beside the repository) or SemanticKITTI-format scans
(--dataset semantickitti, kitti_standard's configuration; default root
../shared/data/semantickitti-sample, whose one real scan is subsampled to 50 points). One
forward of each backend's network records every sparse convolution's input (with the
kernel maps it carries, so a layer that reuses a key's map reuses it here too); each layer
is then timed on its own input:
- forward (no grad) for both backends, summed per layer type (submanifold, strided,
  inverse; a 1x1x1 kernel counts as submanifold);
- forward + backward (input and weight gradients) for the harness's backend only (spconv's
  CPU build has no backward);
- the harness's kernel-map build alone (a map reused through its indice_key costs nothing).
The whole sparse network's forward is timed too. Backends run interleaved, --repeats
rounds, medians printed, with ratios harness / spconv (below 1: the harness is faster).

spconv's CPU build refuses a fused bias ("cpu don't support act and bias"); the spconv
backend's convolutions (methods/voxel/sparse/backends.py) add it after the product on a
CPU, so Cylinder3D's biased logits layer runs there too.

Run: python benchmarks/bench_sparse.py [--methods cylinder3d 2dpass] [--dataset pandaset|semantickitti]
     [--root DIR] [--scans 2] [--repeats 3] [--threads 1] [--device cpu|cuda] [--profile]
     [--set KEY=VALUE ...]
spconv runs where it is installed (`pip install -e '.[sparse]'`), always on one thread.
"""

from __future__ import annotations

import argparse
import copy
import statistics
import time
from collections import defaultdict
from pathlib import Path

import torch

from methods.voxel.sparse import sparse_modules, spconv_available

ROOT = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "pandaset-002"
KINDS = {"SubMConv3d": "submanifold", "SparseConv3d": "strided", "SparseInverseConv3d": "inverse"}


DATASETS = {  # --dataset: (split whose config and frames are used, default root)
    "pandaset": ("pandaset_002", ROOT),
    "semantickitti": ("kitti_standard", ROOT.parent / "semantickitti-sample"),
}


def dataset_frames(dataset: str, split, root: Path, scans: int):
    """The first `scans` frames: pandaset_002's validation scans, or every SemanticKITTI-format
    scan under root/sequences (the shared sample is one real scan of sequence 00, which no
    split's part lists alone)."""
    from harness.data.dataset import FrameRef, part_frames
    from harness.data.readers import reader_for

    if dataset == "pandaset":
        return part_frames(split, root, ("val",))[:scans]
    reader = reader_for(split.dataset)
    sequences = sorted(p.name for p in (root / "sequences").iterdir() if p.is_dir())
    frames = [FrameRef(seq, f) for seq in sequences for f in reader.list_frames(root, seq)]
    return frames[:scans]


def real_batches(method_name: str, dataset: str, root: Path, scans: int, overrides: list[str]):
    """The method, its config (the authors' sizes) and `scans` one-scan evaluation batches."""
    from harness.data.dataset import EvaluationSet
    from harness.data.splits import load_split
    from harness.train.method import get_method, resolve_config

    split = load_split(DATASETS[dataset][0])
    method = get_method(method_name)
    config = resolve_config(method, split, overrides)
    pipeline = method.pipeline(config, split)
    frames = dataset_frames(dataset, split, root, scans)
    items = EvaluationSet(split, root, frames, pipeline)
    batches = [pipeline.collate([items[i].votes[0]]) for i in range(len(frames))]
    return method, config, split, pipeline, batches


def build(method, config, split, backend: str, state: dict | None):
    torch.manual_seed(0)
    model = method.build_sparse_model(sparse_modules(backend), config, split)
    if state is not None:
        model.load_state_dict(state)
    return model.eval()


def recorded_inputs(model, pipeline, batch) -> list[tuple[torch.nn.Module, object]]:
    """(layer, a copy of its input with the kernel maps it carried then) of every sparse
    convolution, in the order the network runs them."""
    calls = []

    def record(layer, inputs):
        x = copy.copy(inputs[0])
        x.indice_dict = dict(x.indice_dict)
        calls.append((layer, x))

    hooks = [
        m.register_forward_pre_hook(record) for m in model.modules() if type(m).__name__ in KINDS
    ]
    with torch.no_grad():
        pipeline.forward(model, batch)
    for hook in hooks:
        hook.remove()
    return calls


def _fresh(x, features):
    x = copy.copy(x)
    x.indice_dict = dict(x.indice_dict)
    return x.replace_feature(features)


def _seconds(fn, *args) -> float:
    _synchronize()
    start = time.perf_counter()
    fn(*args)
    _synchronize()
    return time.perf_counter() - start


def _synchronize() -> None:
    if torch.cuda.is_available() and torch.cuda.is_initialized():
        torch.cuda.synchronize()


def _run_layer(layer, x, backward: bool) -> None:
    features = x.features.detach().requires_grad_(backward)
    with torch.set_grad_enabled(backward):
        out = layer(_fresh(x, features))
        if backward:
            out.features.backward(torch.ones_like(out.features))


def _build_map(layer, x) -> None:
    layer._kernel_map(_fresh(x, x.features))


def _network_forward(pipeline, model, batch) -> None:
    with torch.no_grad():
        pipeline.forward(model, batch)


def layer_times(calls, backward: bool) -> dict[str, float]:
    """Seconds per layer type of running every recorded layer on its input."""
    totals: dict[str, float] = defaultdict(float)
    for layer, x in calls:
        totals[KINDS[type(layer).__name__]] += _seconds(_run_layer, layer, x, backward)
    return totals


def map_times(calls) -> dict[str, float]:
    totals: dict[str, float] = defaultdict(float)
    for layer, x in calls:
        if not layer.conv1x1:
            totals[KINDS[type(layer).__name__]] += _seconds(_build_map, layer, x)
    return totals


def profile_layers(calls) -> None:
    """torch's profiler over one forward of every recorded layer of the harness's backend
    (the compiled loops show inside _GatherProductScatter's own time)."""
    from torch.profiler import profile

    with profile() as prof:
        layer_times(calls, False)
    print(prof.key_averages().table(sort_by="self_cpu_time_total", row_limit=12))


def bench_method(name: str, args: argparse.Namespace) -> None:
    scans, repeats, threads, device = args.scans, args.repeats, args.threads, args.device
    method, config, split, pipeline, batches = real_batches(
        name, args.dataset, args.root, scans, args.set
    )
    batches = [batch.to(device) for batch in batches]
    backends = ["harness"] + (["spconv"] if spconv_available() else [])
    harness_model = build(method, config, split, "harness", None)
    models = {"harness": harness_model.to(device)}
    if "spconv" in backends:
        spconv_model = build(method, config, split, "spconv", harness_model.state_dict())
        models["spconv"] = spconv_model.to(device)
    samples: dict[str, list[float]] = defaultdict(list)
    sites = []
    for batch in batches:
        calls = {b: recorded_inputs(models[b], pipeline, batch) for b in backends}
        sites.append(len(calls["harness"][0][1].indices))
        for _ in range(repeats):  # interleaved: harness, spconv, harness, ...
            for backend in backends:
                torch.set_num_threads(threads if backend == "harness" else 1)
                network = _seconds(_network_forward, pipeline, models[backend], batch)
                samples[f"{backend} network forward"].append(network)
                for kind, s in layer_times(calls[backend], False).items():
                    samples[f"{backend} {kind} forward"].append(s)
                if backend == "harness":
                    for kind, s in layer_times(calls[backend], True).items():
                        samples[f"{backend} {kind} forward+backward"].append(s)
                    for kind, s in map_times(calls[backend]).items():
                        samples[f"{backend} {kind} kernel map"].append(s)
    torch.set_num_threads(threads)
    if args.profile:
        profile_layers(calls["harness"])
    median = {key: statistics.median(values) for key, values in samples.items()}
    print(f"\n{name}: {len(batches)} real scans ({', '.join(map(str, sites))} input voxels), "
          f"{repeats} interleaved repeats, {device}, harness on {threads} thread(s), spconv on 1;"
          " ms per scan (median)")  # fmt: skip
    print(f"{'':32s} {'harness':>10s} {'spconv':>10s} {'ratio':>7s}")
    for key in sorted({k.split(" ", 1)[1] for k in median}):
        ours, theirs = median.get(f"harness {key}"), median.get(f"spconv {key}")
        ratio = f"{ours / theirs:7.2f}" if ours is not None and theirs else ""
        print(
            f"{key:32s} {ours * 1e3:10.1f} {theirs * 1e3 if theirs else float('nan'):10.1f} {ratio}"
        )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--methods", nargs="+", default=["cylinder3d", "2dpass"],
                        help="voxel methods whose networks and inputs are timed")  # fmt: skip
    parser.add_argument("--dataset", choices=sorted(DATASETS), default="pandaset",
                        help="real scans: pandaset_002's validation frames (config of pandaset_002) "
                        "or SemanticKITTI-format scans (config of kitti_standard)")  # fmt: skip
    parser.add_argument("--root", type=Path, default=None,
                        help="the dataset's folder (default: ../shared/data/pandaset-002 or "
                        "../shared/data/semantickitti-sample beside the repository)")  # fmt: skip
    parser.add_argument(
        "--scans", type=int, default=2, help="real scans (the first ones), one a batch"
    )
    parser.add_argument("--repeats", type=int, default=3, help="interleaved rounds per scan")
    parser.add_argument("--threads", type=int, default=1, help="threads of the harness's backend")
    parser.add_argument("--device", type=torch.device, default="cpu", help="cpu or cuda")
    parser.add_argument("--profile", action="store_true",
                        help="also print torch's profile of our layers' forward on the last scan")  # fmt: skip
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                        help="a config override for every method (default: the authors' sizes)")  # fmt: skip
    args = parser.parse_args()
    args.root = args.root or DATASETS[args.dataset][1]
    if not args.root.is_dir():
        raise SystemExit(f"--root {args.root}: not a directory (the {args.dataset} scans)")
    if not spconv_available():
        print("spconv: not installed (pip install -e '.[sparse]'); the harness's backend only")
    for name in args.methods:
        bench_method(name, args)


if __name__ == "__main__":
    main()
