"""`harness bench`: inference time per scan (Tab. 7), preprocessing and model timed apart.

Each scan of the evaluation part is preprocessed as at evaluation (every point kept,
upsampling index built) and run through the model alone (batch of one, eval mode, no
gradient); the first `warmup` scans are not counted. Reported: the median per scan of
each stage. On CUDA the clock waits for the device before each reading.
"""

from __future__ import annotations

import statistics
import time
import warnings
from pathlib import Path
from typing import TYPE_CHECKING

from harness.errors import HarnessError, SkippedRecord

if TYPE_CHECKING:
    import torch

    from harness.run.runner import RunRequest


def _sync(device: torch.device) -> None:
    import torch

    if device.type == "cuda":
        torch.cuda.synchronize(device)


def run_bench(request: RunRequest, scans: int = 50, warmup: int = 5) -> dict:
    # Imported here: `harness tables` and `harness report` read bench records through
    # load_bench_records, and torch's import (about 1 s) is start-up they do not need.
    import torch
    from tqdm import tqdm

    from harness import atomic, jsontext
    from harness.data.dataset import part_frames, read_frame
    from harness.names import sanitise
    from harness.run.provenance import environment
    from harness.run.runner import budgeted, prepare, run_identity

    request = budgeted(request)
    method, split, config, root, device = prepare(request)
    identity = run_identity(request, method, split, config, root, device)
    model = method.build_model(config, split, device).to(device).eval()
    frames = part_frames(split, root, (request.eval_part,))[: scans + warmup]
    pipeline = method.pipeline(config, split)
    pre_ms, model_ms, points = [], [], []
    use_amp = config.train.amp and device.type == "cuda"
    for i, ref in enumerate(tqdm(frames, desc="bench", unit="scan", disable=not request.progress)):
        scan = read_frame(split, root, ref, config.data.laser_root)
        start = time.perf_counter()
        sample = pipeline.evaluation_sample(scan, None)
        batch = pipeline.collate([sample])
        middle = time.perf_counter()
        batch = batch.to(device)
        _sync(device)
        begin = time.perf_counter()
        with (
            torch.no_grad(),
            torch.autocast(device_type=device.type, dtype=torch.float16, enabled=use_amp),
        ):
            pipeline.forward(model, batch)
        _sync(device)
        end = time.perf_counter()
        if i >= warmup:
            pre_ms.append(1000 * (middle - start))
            model_ms.append(1000 * (end - begin))
            points.append(len(sample))
    if not model_ms:
        raise HarnessError(
            f"--warmup {warmup}: no scans left to time; part {request.eval_part} has {len(frames)}"
        )
    record = {
        "method": method.name, "split": split.name, "eval_part": request.eval_part,
        "variant": identity.variant, "run_set": identity.to_dict(),
        "config": config.to_dict(), "config_hash": config.digest(), "scans": len(model_ms), "warmup": warmup,
        "model_ms_median": statistics.median(model_ms), "preprocess_ms_median": statistics.median(pre_ms),
        "model_ms_all": [round(v, 3) for v in model_ms], "points_median": statistics.median(points),
        "mixed_precision": use_amp, "environment": environment(device),
        "finished_at": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
    }  # fmt: skip
    stamp = time.strftime("%Y%m%d-%H%M%S")
    path = (
        Path(request.results) / "bench" / sanitise(method.name) / sanitise(split.name)
        / identity.folder / f"{device.type}-{stamp}.json"
    )  # fmt: skip
    atomic.write_text(path, jsontext.dumps(record, indent=1, sort_keys=True) + "\n")
    record["record_path"] = str(path)
    return record


def load_bench_records(results: Path) -> list[dict]:
    """Every bench record under RESULTS/bench that reads whole and holds together; each other
    one is named in a `skipped:` line, as a damaged run record is."""
    from harness.run.records import read_json

    records = []
    for path in sorted(Path(results).glob("bench/*/*/*/*.json")):
        try:
            record = read_json(path, "bench record")
            check_bench_record(record, path)
        except HarnessError as exc:
            warnings.warn(f"skipped: {exc}", SkippedRecord, stacklevel=1)  # one site, printed once
            continue
        records.append({**record, "record_path": str(path)})  # as a run record's loader adds
    return records


def check_bench_record(record, path: Path) -> None:
    """Refuse a bench record the tables would misread: not an object, a field missing or of
    another kind, lying in another method's or run set's folder, or a median that is not its
    own timings' (edited by hand, or cut short)."""
    from harness.names import sanitise

    def wrong(problem: str) -> HarnessError:
        return HarnessError(f"{path}: not a bench record of `harness bench` ({problem})")

    if not isinstance(record, dict):
        raise wrong(f"a JSON {type(record).__name__}, not an object")
    kinds = {"method": str, "split": str, "variant": str, "finished_at": str, "run_set": dict,
             "environment": dict, "model_ms_all": list, "model_ms_median": (int, float)}  # fmt: skip
    for key, kind in kinds.items():
        if not isinstance(record.get(key), kind) or isinstance(record.get(key), bool):
            raise wrong(f"{key!r} missing or not a {getattr(kind, '__name__', 'number')}")
    digest = record["run_set"].get("digest")
    if not isinstance(digest, str) or not isinstance(record["environment"].get("device"), str):
        raise wrong("its run set's digest or its device is missing")
    folders = (sanitise(record["method"]), sanitise(record["split"]))
    if (path.parent.parent.parent.name, path.parent.parent.name) != folders or not (
        path.parent.name.endswith(f"-{digest}")
    ):
        raise wrong(f"it names {record['method']}/{record['split']} [{digest}], not this folder")
    timings = record["model_ms_all"]
    if not timings or not all(isinstance(t, int | float) for t in timings):
        raise wrong("'model_ms_all' holds no timings")
    # The stored timings are rounded to 0.001 ms; their median is the record's within that.
    if not abs(statistics.median(timings) - record["model_ms_median"]) <= 0.001:
        raise wrong(
            f"its median {record['model_ms_median']} ms is not that of its timings "
            f"({statistics.median(timings):.3f} ms)"
        )
