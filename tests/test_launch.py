import json

import pytest

from harness.runner import RunRequest

TINY = ["model.depth=2", "model.channels=8", "train.epochs=1"]


def test_submitit_job_array_with_the_local_executor(toy_root, tmp_path):
    submitit = pytest.importorskip("submitit")
    from harness.launch import submit_repeats

    request = RunRequest("waffleiron", "toy", toy_root, tmp_path / "results", repeats=2, overrides=TINY,
                         progress=False, cache_dir=tmp_path / "cache")  # fmt: skip
    executor = submitit.LocalExecutor(folder=tmp_path / "jobs")
    executor.update_parameters(timeout_min=10)
    jobs = submit_repeats(request, executor=executor)
    outcomes = [job.result() for job in jobs]
    assert [[o.repeat for o in out] for out in outcomes] == [[0], [1]]
    records = [
        json.loads(p.read_text()) for p in (tmp_path / "results").glob("runs/*/*/*/*/record.json")
    ]
    assert sorted(r["repeat"] for r in records) == [0, 1]
    assert len({r["seed"] for r in records}) == 2
