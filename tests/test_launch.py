import json

import pytest

from harness.run.runner import RunRequest

TINY = ["model.depth=2", "model.channels=8", "train.epochs=1", "optim.warmup_epochs=0.5"]


def test_submitit_job_array_with_the_local_executor(toy_root, tmp_path):
    submitit = pytest.importorskip("submitit")
    from harness.run.launch import submit_repeats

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


def test_a_busy_run_is_left_alone_by_every_rank(toy_root, tmp_path):
    # Finding 9: rank 0 holds no lock when another process does; before, the other rank
    # trained alone and hung in its first collective. Rank 0 now decides for all.
    import os
    import subprocess
    import sys

    from harness.run.locks import RunLock
    from tests.conftest import run_folder

    results = tmp_path / "results"
    request = RunRequest("waffleiron", "toy", toy_root, results, overrides=TINY, progress=False)
    folder = run_folder(request, processes=2)
    folder.mkdir(parents=True)
    held = RunLock(folder / "lock")
    assert held.acquire()  # this (live) process holds it: busy
    command = "run --method waffleiron --split toy --processes 2 --quiet".split()
    argv = [sys.executable, "-m", "harness.cli", *command, "--root", str(toy_root)]
    argv += ["--results", str(results)] + [a for o in TINY for a in ("--set", o)]
    # native: the in-process run_folder above runs with the numerics this process loaded
    env = dict(os.environ, HARNESS_CACHE=str(tmp_path / "cache"), HARNESS_NUMERICS="native")
    done = subprocess.run(argv, capture_output=True, text=True, timeout=180, env=env)
    assert done.returncode == 0, done.stderr[-2000:]
    assert "0 finished runs" in done.stdout
    assert sorted(p.name for p in folder.iterdir()) == ["lock"]  # nobody trained it
    held.release()


def test_repeats_side_by_side_are_the_runs_one_after_the_other(toy_root, tmp_path):
    from harness.run.runner import run_repeats
    from harness.run.side_by_side import run_side_by_side

    def request(results):
        return RunRequest("waffleiron", "toy", toy_root, tmp_path / results, repeats=3, overrides=TINY,
                          progress=False, cache_dir=tmp_path / "cache")  # fmt: skip

    heard = []
    side = run_side_by_side(request("side"), jobs=2, on_outcome=heard.append)
    alone = run_repeats(request("alone"))
    assert sorted(o.repeat for o in heard) == [0, 1, 2]  # each repeat heard of once
    assert [o.status for o in side] == ["finished"] * 3
    for s, a in zip(side, alone, strict=True):
        assert (s.repeat, s.seed, s.folder.relative_to(tmp_path / "side")) == (
            a.repeat, a.seed, a.folder.relative_to(tmp_path / "alone"),
        )  # fmt: skip
        assert s.record["confusion"] == a.record["confusion"]
        assert [e["loss"] for e in s.record["history"]] == [e["loss"] for e in a.record["history"]]


@pytest.mark.parametrize(
    "other", [["--processes", "2"], ["--launcher", "submitit"], ["--device", "cuda"]]
)
def test_jobs_with_another_launcher_is_refused_in_one_line(other, tmp_path, capsys):
    from harness.cli.main import main

    argv = ["run", "--method", "3pnet", "--split", "toy", "--repeats", "2", "--jobs", "2"]
    assert main(argv + other + ["--results", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("harness: error: --jobs 2 runs repeats side by side") and "\n" not in err
    assert other[0] in err
    assert not any(tmp_path.iterdir())  # refused before any work


@pytest.mark.parametrize("launcher", [["--processes", "2"], ["--launcher", "submitit"]])
@pytest.mark.parametrize(
    "bad, message",
    [
        (["--set", "train.epochs=0"], "train.epochs: must be a finite number >= 1, got 0"),
        (["--eval-part", "train"], "--eval-part train: part train of split toy is the training"),
    ],
)
def test_a_bad_setting_is_refused_before_a_launcher_starts(
    launcher, bad, message, tmp_path, capsys
):
    """As a plain run refuses it: one line, before a job is queued or a rank spawned (they
    gave a traceback in the job's log, or in every rank)."""
    from harness.cli.main import main

    argv = ["run", "--method", "3pnet", "--split", "toy", "--results", str(tmp_path)]
    assert main(argv + launcher + bad) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith(f"harness: error: {message}")
    assert "\n" not in err and not any(tmp_path.iterdir())


@pytest.mark.parametrize(
    "flags, message",
    [
        (["--wait"], "--wait applies to --launcher submitit only"),
        (["--slurm-partition", "gpu"], "--slurm-partition applies to --launcher submitit only"),
        (["--slurm-minutes", "30"], "--slurm-minutes applies to --launcher submitit only"),
        (["--track-uri", "http://mlflow:5000"], "and the run tracks nothing"),
        (["--track", "tensorboard", "--track-uri", "x"], "and the run tracks to tensorboard"),
    ],
)
def test_a_flag_the_run_would_ignore_is_refused(flags, message, tmp_path, capsys):
    """Each trained as if it were not there: a time limit, a tracking server never used."""
    from harness.cli.main import main

    argv = ["run", "--method", "3pnet", "--split", "toy", "--results", str(tmp_path)]
    assert main(argv + flags) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("harness: error: ") and message in err and "\n" not in err
    assert not any(tmp_path.iterdir())


@pytest.mark.parametrize("ended", ["killed", "interrupted"])
def test_a_side_by_side_process_ending_without_a_result_is_one_clear_error(ended):
    from concurrent.futures import Future
    from concurrent.futures.process import BrokenProcessPool

    from harness.errors import HarnessError
    from harness.run.side_by_side import _outcome

    future = Future()
    if ended == "killed":
        future.set_exception(BrokenProcessPool("a child process terminated abruptly"))
    else:
        future.set_result([])  # what a process stopped by SIGINT returns
    with pytest.raises(HarnessError, match="resumes every unfinished repeat"):
        _outcome(future)


@pytest.mark.parametrize(("cores", "noted"), [(2, True), (4, False)])
def test_jobs_whose_threads_outnumber_the_cores_are_noted(cores, noted, monkeypatch, capsys):
    import argparse
    import os

    from harness.cli.run import _check_side_by_side

    monkeypatch.setattr(os, "sched_getaffinity", lambda pid: set(range(cores)), raising=False)
    monkeypatch.setenv("HARNESS_NUMERICS", "portable")  # 2 threads a process
    args = argparse.Namespace(jobs=2, repeats=5, processes=1, launcher="local", device="cpu")
    _check_side_by_side(args)
    err = capsys.readouterr().err
    assert ("2 processes of 2 threads share 2 cores" in err) == noted, err


def test_a_side_by_side_process_sets_its_environment_before_torch_loads():
    from harness.run.side_by_side import PROCESS_ENVIRONMENT, process_pool
    from tests.side_by_side_probe import at_start

    with process_pool(1) as pool:
        variables, torch_loaded, group_leader, ctrl_c = pool.submit(at_start).result()
    assert variables == PROCESS_ENVIRONMENT  # OpenMP reads them when torch loads, after this
    assert not torch_loaded
    assert group_leader  # a Ctrl-C at the terminal reaches only the starting process
    assert ctrl_c == "ignored"  # an idle process it stopped would break the pool
