"""Portable numerics (harness/numerics.py) and `harness rerun` (harness/run/rerun.py).

The runs go through subprocesses: the pins are environment variables the libraries read once,
when they load, which in this test process happened long ago."""

from __future__ import annotations

import copy
import json
import os
import subprocess
import sys

import pytest

from harness.errors import HarnessError
from harness.numerics import PORTABLE_THREADS, isa_class, requested_mode
from harness.run.rerun import compare, environment_difference, first_parting_epoch

TINY = ["model.depth=2", "model.channels=8", "train.epochs=2"]


def test_isa_class_is_the_widest_vector_extension():
    assert isa_class({"sse4_2", "avx", "avx2", "avx512f"}) == "avx512"
    assert isa_class({"sse4_2", "avx", "avx2", "fma"}) == "avx2"
    assert isa_class({"sse4_2", "avx2", "avx512f", "amx_tile"}) == "amx"
    assert isa_class({"sse4_2"}) == "default"


def test_an_unknown_mode_is_refused(monkeypatch):
    monkeypatch.setenv("HARNESS_NUMERICS", "fast")
    with pytest.raises(HarnessError, match="HARNESS_NUMERICS='fast'"):
        requested_mode()
    assert requested_mode("native") == "native"


def _scores(confusion):
    return {"confusion": confusion, "miou_all": 0.0}


def test_compare_names_the_cells_the_epoch_and_the_environment():
    record = {
        "parts": {"val": _scores([[5, 1], [0, 4]]), "test": _scores([[3, 0], [0, 3]])},
        "miou_all": 50.0,
        "run_set": {"digest": "abc"},
        "history": [
            {"epoch": 1, "loss": 2.0},
            {"epoch": 2, "loss": 1.5},
            {"epoch": 3, "loss": 1.2},
        ],
        "environment": {"cpu_model": "A", "numerics": {"mode": "native", "isa_class": "avx512"}},
    }
    again = copy.deepcopy(record)
    again["parts"]["val"]["confusion"] = [[4, 2], [0, 4]]  # one point moved within row 0
    again["miou_all"] = 47.5
    again["history"][1]["loss"] = 1.5000001
    again["environment"]["numerics"]["isa_class"] = "avx2"
    found = compare(record, again)
    assert found.cells == {"val": 2, "test": 0} and not found.identical
    assert found.miou_change == -2.5 and found.loss_parts_at == 2 and found.same_run_set
    assert found.environment == {"numerics.isa_class": ("avx512", "avx2")}
    text = "\n".join(found.lines())
    assert "differs in 2 confusion cells (val 2); mIoU -2.5000" in text
    assert "epoch 2" in text and "numerics.isa_class: 'avx512' -> 'avx2'" in text
    assert compare(record, copy.deepcopy(record)).identical
    missed = copy.deepcopy(record)
    missed["parts"]["test"]["misses"] = [0, 2]  # a miss count differs (none stored: zeros)
    assert compare(record, missed).cells == {"val": 0, "test": 1}


def test_rerun_shows_the_code_commit_apart_and_reads_an_old_kernel_switch():
    """Another commit is the code, not the numerics: its own line, not an environment
    difference. An old record's generic_kernels=true (1 or reference, unknown which) and a
    new one's "off" differ; its false and "off" are the same setting."""
    record = {"parts": {"val": _scores([[5, 1], [0, 4]])}, "miou_all": 50.0,
              "environment": {"git_commit": "abc123", "generic_kernels": True}}  # fmt: skip
    again = copy.deepcopy(record)
    again["environment"] = {"git_commit": "def456", "generic_kernels": "off"}
    found = compare(record, again)
    assert found.code_commit == ("abc123", "def456")
    assert list(found.environment) == ["generic_kernels"]
    text = "\n".join(found.lines())
    assert "code commit (record -> rerun): 'abc123' -> 'def456'" in text
    assert "  git_commit:" not in text
    assert environment_difference({"generic_kernels": False}, {"generic_kernels": "off"}) == {}
    assert environment_difference(
        {"generic_kernels": "reference"}, {"generic_kernels": "generic"}
    ) == {"generic_kernels": ("reference", "generic")}


def test_environment_difference_sees_a_key_one_side_lacks():
    assert environment_difference({"a": 1}, {"a": 1, "b": {"c": 2}}) == {"b.c": (None, 2)}
    assert first_parting_epoch([{"epoch": 1, "loss": 1.0}], [{"epoch": 1, "loss": 1.0}]) is None


def _harness(args, threads, cache):
    env = dict(os.environ, OMP_NUM_THREADS=str(threads), HARNESS_CACHE=str(cache))
    env.pop("HARNESS_NUMERICS", None)  # the default: portable
    return subprocess.run([sys.executable, "-m", "harness.cli", *args], capture_output=True,
                          text=True, env=env, timeout=300)  # fmt: skip


def test_a_toy_record_reruns_identically_with_another_thread_count(toy_root, tmp_path):
    sets = [a for o in TINY for a in ("--set", o)]
    run = ["run", "--method", "3pnet", "--split", "toy", "--root", str(toy_root), "--quiet"]
    done = _harness([*run, "--results", str(tmp_path / "one"), *sets], 1, tmp_path / "cache")
    assert done.returncode == 0, done.stderr[-2000:]
    [path] = (tmp_path / "one").glob("runs/*/*/*/*/record.json")
    record = json.loads(path.read_text())
    numerics = record["environment"]["numerics"]
    assert numerics["mode"] == "portable" and record["protocol"]["numerics"] == "portable"
    assert numerics["torch_cpu_capability"] == "AVX2" and numerics["onednn_enabled"]
    assert numerics["torch_threads"] == PORTABLE_THREADS  # whatever OMP_NUM_THREADS says
    again = _harness(
        ["rerun", str(path), "--results", str(tmp_path / "two")], 2, tmp_path / "cache"
    )
    assert again.returncode == 0, again.stdout + again.stderr[-2000:]
    assert again.stdout.startswith("identical")
    [second] = (tmp_path / "two").glob("runs/*/*/*/*/record.json")
    rerun = json.loads(second.read_text())
    assert all(rerun["parts"][p]["confusion"] == s["confusion"] for p, s in record["parts"].items())
    assert [e["loss"] for e in rerun["history"]] == [e["loss"] for e in record["history"]]
    assert rerun["run_set"]["digest"] == record["run_set"]["digest"]
    assert json.loads(path.read_text()) == record  # the record itself is untouched
    # The record with one count moved by hand: the rerun names the cells it finds.
    edited = copy.deepcopy(record)
    row = edited["parts"]["val"]["confusion"][0]
    moved = next(j for j, v in enumerate(row) if v > 0)
    row[moved] -= 1
    row[(moved + 1) % len(row)] += 1
    edited["environment"]["cpu_model"] = "another CPU"
    found = compare(edited, rerun)
    assert found.cells["val"] == 2
    assert found.environment["cpu_model"] == ("another CPU", record["environment"]["cpu_model"])


def test_rerun_refuses_the_records_own_results_folder(tmp_path):
    from tests.test_records import _hand_record

    path = _hand_record(tmp_path)
    done = _harness(["rerun", str(path), "--results", str(tmp_path)], 1, tmp_path / "cache")
    assert done.returncode == 2 and "the record's own results folder" in done.stderr


# What a CPU without AVX-512 offers each library: the machine the portable mode must equal.
AVX2_MACHINE = {
    "ATEN_CPU_CAPABILITY": "avx2",
    "ONEDNN_MAX_CPU_ISA": "AVX2",
    "MKL_ENABLE_INSTRUCTIONS": "AVX2",
    "NUMBA_CPU_NAME": "haswell",
    "OPENBLAS_CORETYPE": "Haswell",
    "NPY_DISABLE_CPU_FEATURES": "X86_V4 AVX512_ICL AVX512_SPR",  # numpy >= 2.4's names
}


def _probe(*jobs, **env) -> list[str]:
    """Each job's digest, all probed in one process under `env` (tests/numerics_probe.py)."""
    args = [arg for job in jobs for arg in ("+", *job)][1:]
    done = subprocess.run(
        [sys.executable, "-m", "tests.numerics_probe", *args], capture_output=True, text=True,
        env=dict({k: v for k, v in os.environ.items() if k != "HARNESS_NUMERICS"}, **env),
        timeout=300,
    )  # fmt: skip
    assert done.returncode == 0, done.stderr[-2000:]
    digests = done.stdout.split()
    assert len(digests) == len(jobs), done.stdout
    return digests


@pytest.mark.skipif(isa_class() not in ("avx512", "amx"), reason="needs a CPU above AVX2")
def test_portable_numerics_equal_those_of_an_avx2_machine(toy_root, shared_data):
    """The portable mode on this AVX-512 CPU and every library held at AVX2 give the same bytes:
    each method's evaluation samples of three real scans, and one training step on toy scans.
    The native mode differs (so the probe sees the instruction set); before numpy's ufuncs
    were pinned, the portable samples differed too (arctan2, arcsin)."""
    root = shared_data / "pandaset-002"
    if not root.is_dir():
        pytest.skip("../shared/data/pandaset-002 is not present")
    real = ["pandaset_002", str(root), "3"]
    toy = ["toy", str(toy_root), "2", "--train"]
    portable = _probe(real, toy)
    assert _probe(real, toy, **AVX2_MACHINE) == portable
    assert _probe(real, HARNESS_NUMERICS="native") != portable[:1]


# The operations that split their sums by thread count between 1 and 2 threads at the toy
# sizes (benchmarks/thread_dependence.py; docs/performance.md, "Thread counts"): oneDNN's 1x1
# convolutions (forward and backward) and a 3x3 convolution's weight gradient in both; in
# FRNet also BatchNorm over point rows and channels-last maps, and MKL's long weight-gradient
# products. The portable mode fixes the count at 2, so their records still repeat.
THREAD_DEPENDENT = "oneDNN 1x1 convolutions and 3x3 weight gradients, BatchNorm over rows"
THREAD_METHODS = ("3pnet", "frnet", "cenet")


@pytest.fixture(scope="module")
def steps_by_threads(toy_root) -> dict[int, dict[str, str]]:
    """threads -> method -> its toy step's digest: one probe process per thread count, each
    method its own probe (one process per method and count paid 5 s of imports each)."""
    steps = [["toy", str(toy_root), "2", "--train", "--methods", m] for m in THREAD_METHODS]
    return {
        threads: dict(
            zip(THREAD_METHODS, _probe(*[[*s, "--threads", str(threads)] for s in steps]))
        )
        for threads in (1, 2)
    }


@pytest.mark.parametrize(
    "method",
    [
        "3pnet",
        pytest.param("frnet", marks=pytest.mark.xfail(reason=THREAD_DEPENDENT, strict=True)),
        pytest.param("cenet", marks=pytest.mark.xfail(reason=THREAD_DEPENDENT, strict=True)),
    ],
)
def test_one_training_step_is_the_same_at_1_and_2_threads(method, steps_by_threads):
    """Loss and every gradient of one toy training step, in the portable mode, as bytes. strict
    xfail: once FRNet's or CENet's step repeats at both counts, this reports it."""
    assert steps_by_threads[1][method] == steps_by_threads[2][method]


@pytest.mark.xdist_group("two_rank_runs")  # its two torch threads must race to show the fault
def test_a_2dpass_training_step_repeats_in_another_process(shared_data):
    """Loss and every gradient of one 2DPASS* step on two real scans, as bytes, equal in two
    processes in the portable mode. The backward of its point gathers is torch's CPU
    index_put_(accumulate=True), which adds atomically across threads above its grain size:
    without the deterministic flag each process gave other gradients (at this size, 8
    channels, 3 of 3; at one scan, or one block, the races never showed)."""
    root = shared_data / "pandaset-002"
    if not root.is_dir():
        pytest.skip("../shared/data/pandaset-002 is not present")
    step = ["pandaset_002", str(root), "2", "--train", "--methods", "2dpass"]
    step += ["--set", "model.channels=8"]
    assert _probe(step) == _probe(step)  # two processes: one probe each


RACY_PLUGIN = {
    "racy_plugin/__init__.py": """\
        import warnings

        import torch

        from methods.waffleiron.method import SegmenterMethod


        def _racy(module, inputs, output):
            # put_ without accumulate has no deterministic form, on a CPU too.
            torch.zeros(4).put_(torch.tensor([1, 1]), torch.tensor([1.0, 2.0]))
            warnings.warn("the plug-in's own warning")


        class Racy(SegmenterMethod):
            name = "racy"
            summary = "a one-layer Segmenter whose forward calls put_"
            recipe = "racy_plugin:tiny.yaml"

            def build_model(self, config, split, device=torch.device("cpu")):
                model = super().build_model(config, split, device)
                model.register_forward_hook(_racy)
                return model
        """,
}


def test_an_operation_torch_warns_of_is_named_in_the_record(
    toy_root, tmp_path, monkeypatch, capsys
):
    """Under the deterministic flag (warn_only) torch warns of put_ instead of raising; the
    record names it beside the static entries, and every other warning still reaches the
    user. This process loaded torch before the pins, so the flag is set here by hand."""
    import torch

    from harness.cli.main import main
    from harness.run.records import load_records
    from tests.test_plugins import TINY_RECIPE, install

    site = tmp_path / "site"
    install(site, "racy-plugin", "[harness.methods]\nracy = racy_plugin:Racy\n",
            {**RACY_PLUGIN, "racy_plugin/tiny.yaml": TINY_RECIPE})  # fmt: skip
    monkeypatch.syspath_prepend(str(site))
    # two repeats in one process: Python's default filter shows a warning once per place,
    # and the second record must still name the operation
    argv = ["run", "--method", "racy", "--split", "toy", "--root", str(toy_root),
            "--results", str(tmp_path / "results"), "--quiet", "--repeats", "2"]  # fmt: skip
    before = (torch.are_deterministic_algorithms_enabled(),
              torch.is_deterministic_algorithms_warn_only_enabled())  # fmt: skip
    torch.use_deterministic_algorithms(True, warn_only=True)
    try:
        assert main(argv) == 0
    finally:
        torch.use_deterministic_algorithms(before[0], warn_only=before[1])
    err = capsys.readouterr().err
    assert "UserWarning: the plug-in's own warning" in err and "put_" not in err
    records = load_records(tmp_path / "results")
    assert len(records) == 2
    for record in records:
        assert record["environment"]["numerics"]["nondeterministic_ops"] == ["put_"]


@pytest.mark.parametrize("action", ["ignore", "error", "default"])
def test_an_alert_is_recorded_whatever_the_warning_filters_say(action):
    """A filter the user set must neither hide an alert from the record (ignore) nor turn
    it into a failed run (error); torch's text as 2.13 words it for put_."""
    import warnings

    from harness.numerics import nondeterministic_alerts

    text = "put_ does not have a deterministic implementation, but you set 'warn_only=True'"
    with warnings.catch_warnings():
        warnings.simplefilter(action)
        with nondeterministic_alerts() as found:
            warnings.warn(text, UserWarning, stacklevel=1)
            warnings.warn(text, UserWarning, stacklevel=1)
    assert found == ["put_"]
