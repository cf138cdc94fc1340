"""The experiment plans (harness/report/experiments/*.yaml) and `harness reproduce`."""

import pytest

from harness.cli.main import main
from harness.data.splits import load_split
from harness.report.plan import all_tables, load_plan
from harness.report.tables import load_reported
from harness.train.method import get_method, resolve_config
from harness.variants import variant_overrides


def _config(spec):
    return resolve_config(
        get_method(spec.method), load_split(spec.split), variant_overrides(spec.variant)
    )


def test_every_planned_row_resolves():
    for table in all_tables().values():
        for spec in table.specs():
            _config(spec)  # unknown keys or values of a variant fail here


def test_ablation_rows_have_the_papers_switches():
    reported = load_reported()["ablation-study"]["rows"]
    plan = load_plan("paper")["ablation-study"]
    assert len(plan.rows) == len(reported)
    for row, planned in zip(reported, plan.rows):
        c = _config(planned.spec)
        switches = [c.model.gate, c.model.layer_skip, "polar" in c.model.planes,
                    c.augment.instance_cutmix, c.augment.instance_cutmix and c.augment.geometry_aware]  # fmt: skip
        assert switches == row["switches"], planned.spec


def test_augmentation_cells_match_their_column_and_point_cloud():
    plan = load_plan("paper")["augmentation_comparison"]
    reported = load_reported()["augmentation_comparison"]["rows"]
    for r in reported:
        if r["method"] not in ("WaffleIron", "WaffleAndRange", "3PNet (Our)"):
            continue
        for column in ("baseline", "cutmix", "geometry_aware"):
            planned = plan.row_for(r["method"], column=column, full_pc=r["full_pc"])
            c = _config(planned.spec)
            full = c.data.max_points is None or c.data.max_points >= 200_000
            assert full == r["full_pc"]
            assert c.augment.instance_cutmix == (column != "baseline")
            assert c.augment.geometry_aware == (column == "geometry_aware")
    # The paper's "+ CutMix" row of Tab. 1 is geometry-aware Instance CutMix.
    tab1 = load_plan("paper")["val-semantickitti-sdata"]
    assert tab1.row_for("3PNet + CutMix (Our)").spec.variant == "ga-cutmix"


def test_reproduce_list(capsys, tmp_path):
    assert main(["reproduce", "--list", "--results", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    assert "toy (toy plan, split toy)" in out and "ablation-study (paper plan" in out
    assert "  3pnet            ga-cutmix            not run" in out
    assert "no-gate" in out and "model.gate=false" in out


def test_reproduce_runs_the_missing_rows_and_renders(monkeypatch, tmp_path, capsys):
    import harness.run.provenance as provenance
    import harness.run.reproduce as reproduce

    monkeypatch.setattr(provenance, "git_commit", lambda: "abc123")  # a clean checkout
    asked = []
    monkeypatch.setattr(
        reproduce, "run_repeats", lambda request, on_outcome=None: asked.append(request)
    )
    with pytest.raises(Exception, match="no finished runs after reproducing toy"):
        reproduce.reproduce("toy", None, tmp_path / "results", tmp_path / "out")
    assert [(r.method, r.variant, r.repeats) for r in asked] == [
        ("3pnet", "ci", 2),
        ("waffleiron", "ci", 2),
    ]
    assert main(["reproduce", "tab-99", "--results", str(tmp_path)]) == 2
    assert "no such table in the plans; known: val-semantickitti-sdata" in capsys.readouterr().err


def test_reproduce_refuses_a_dirty_checkout_unless_allowed(monkeypatch, tmp_path, capsys):
    import harness.run.provenance as provenance
    import harness.run.reproduce as reproduce

    asked = []
    monkeypatch.setattr(provenance, "git_commit", lambda: "abc123-dirty")
    monkeypatch.setattr(
        reproduce, "run_repeats", lambda request, on_outcome=None: asked.append(request)
    )
    assert (
        main(["reproduce", "toy", "--results", str(tmp_path / "r"), "--out", str(tmp_path / "o")])
        == 2
    )
    assert "uncommitted changes (abc123-dirty)" in capsys.readouterr().err and asked == []
    with pytest.raises(Exception, match="no finished runs"):
        reproduce.reproduce("toy", None, tmp_path / "r", tmp_path / "o", allow_dirty=True)
    assert asked and all(r.allow_dirty for r in asked)


def test_a_checkout_is_dirty_by_its_code_not_by_its_results(tmp_path):
    # provenance.py in a repository of its own: git_commit reads the checkout it lies in
    import importlib.util
    import shutil
    import subprocess

    from harness.run import provenance

    (tmp_path / "harness" / "run").mkdir(parents=True)
    (tmp_path / "results").mkdir()
    copy = tmp_path / "harness" / "run" / "provenance.py"
    shutil.copy(provenance.__file__, copy)
    (tmp_path / "results" / "record.json").write_text("{}")

    def git(*args):
        subprocess.run(["git", *args], cwd=tmp_path, check=True, capture_output=True)

    git("init", "-q")
    git("add", ".")
    git("-c", "user.name=t", "-c", "user.email=t@t", "commit", "-qm", "c")
    spec = importlib.util.spec_from_file_location("provenance_copy", copy)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    clean = module.git_commit()
    assert len(clean) == 40 and not clean.endswith("-dirty")
    git("rm", "-q", "results/record.json")  # a record being replaced by a rerun
    assert module.git_commit() == clean
    copy.write_text(copy.read_text() + "\n# an edit\n")  # the code itself
    assert module.git_commit() == clean + "-dirty"
