import re
import shutil
import subprocess

import pytest

from harness.report.table_files import write_tables
from harness.report.tables import (
    _format,
    column_marks,
    load_reported,
    render_cells,
    render_latex,
    render_markdown,
    reported_table,
    table_from_runs,
    table_miou,
    table_values,
)

from .conftest import SHARED

PAPER = SHARED / "reference" / "3pnet-paper.tex"


def _tabular(tex: str, label: str) -> list:
    """Rows of a table as lists of stripped cells, and the rules between them."""
    start = tex.index(f"\\label{{tab:{label}}}")
    body = tex[tex.index("\\begin{tabular}", start) : tex.index("\\end{tabular}", start)]
    out = []
    for line in body.splitlines()[1:]:
        line = re.sub(r"\\rowcolor\{[^}]*\}", "", line).strip()
        if line.startswith("\\hline"):
            out.append("RULE")
        elif "&" in line:
            out.append([c.strip() for c in line.rstrip().removesuffix("\\\\").split("&")])
    spec = re.search(r"\\begin\{tabular\}\{([^}]*)\}", tex[start:]).group(1).replace(" ", "")
    return [spec] + out


@pytest.fixture(scope="module")
def paper() -> str:
    if not PAPER.is_file():
        pytest.skip("../shared/reference is not present")
    return PAPER.read_text()


@pytest.mark.parametrize(
    "label",
    ["val-semantickitti-sdata", "pandaset-smalldata", "test-semantickitti", "test-pandaset"],
)
def test_reported_tables_equal_the_paper_cell_for_cell(paper, label):
    ours = render_latex(reported_table(label, load_reported()))
    assert _tabular(ours, label) == _tabular(paper, label)
    assert f"\\label{{tab:{label}}}" in ours and "\\resizebox{1.0\\textwidth}" in ours


def test_marks_by_hand():
    assert column_marks([1.3, None, 1.9, 0.0, 1.3, 0.5]) == ["second", "", "best", "", "second", ""]
    assert column_marks([0.0, 0.0]) == ["", ""]
    assert column_marks([0.1, 0.0, 0.0]) == ["best", "", ""]


def _record(method, miou, car, cutmix=False, seed=0, variant=None, digest="d1"):
    classes = load_reported()["per_class"]["val-semantickitti-sdata"]["classes"]
    iou = dict.fromkeys(classes, 10.0)
    iou.update({"car": car, "bicycle": None})
    flags = {
        c: {"in_train": c != "bicycle", "in_eval_truth": True, "predicted": True} for c in classes
    }
    from harness.data.splits import load_split
    from harness.train.method import get_method, resolve_config

    overrides = ["augment.instance_cutmix=true", "augment.geometry_aware=true"] if cutmix else []
    config = resolve_config(get_method(method), load_split("kitti_small"), overrides)
    variant = variant or ("ga-cutmix" if cutmix else "default")
    scores = {"miou_all": miou, "miou_present": miou, "iou": iou, "class_flags": flags}
    return {
        "method": method, "split": "kitti_small", "dataset": "semantickitti", "eval_part": "val",
        "config_hash": config.digest(), "seed": seed, **scores, "parts": {"val": scores},
        "config": config.to_dict(), "classes": classes, "variant": variant,
        "run_set": {"digest": f"{digest}{variant}", "data_digest": "data0000"},
        # two epochs, the loss level at the end: a converged run (tests/test_convergence.py)
        "history": [{"epoch": 1, "loss": 1.0}, {"epoch": 2, "loss": 1.0}],
    }  # fmt: skip


def test_harness_rows_follow_the_reported_ones():
    records = [_record("waffleiron", 30.0, 90.0, seed=s) for s in range(2)]
    records[1]["miou_all"] = records[1]["parts"]["val"]["miou_all"] = 31.0
    records[1]["iou"]["car"] = 91.0
    table = table_from_runs("val-semantickitti-sdata", load_reported(), records, "best")
    names = [r.name for r in table.rows]
    harness = names.index("WaffleIron (harness, best of 2)")
    assert names[harness - 1] == "WaffleIron \\citep{puy2023using}"  # the paper's row stays
    assert "RangeFormer \\citep{kong2023rethinking}" in names
    row = table.rows[harness]
    # bicycle absent from training: \xmark, counted 0 in the table mIoU (18 classes of
    # 10.0, car 91.0, bicycle 0) / 19
    assert row.values[0] == 91.0 and row.values[1] is None
    assert row.miou == pytest.approx((91.0 + 17 * 10.0) / 19)
    mean = table_from_runs("val-semantickitti-sdata", load_reported(), records, "mean")
    row = next(r for r in mean.rows if r.name.startswith("WaffleIron ("))
    assert row.values[0] == 90.5 and row.miou == pytest.approx((90.5 + 170) / 19)
    assert row.miou_spread == pytest.approx(0.5 / 19 * 2**0.5)
    tex = render_latex(mean)
    assert "90.5$\\pm$0.7" in tex
    assert "| WaffleIron (harness, best of 2) |" in render_markdown(table)
    assert "Run sets: waffleiron/default [d1defaul], 2 seeds, data data0000 (val)" in table.note


def test_cutmix_runs_fill_the_cutmix_row():
    table = table_from_runs(
        "val-semantickitti-sdata", load_reported(), [_record("3pnet", 40.0, 95.0, cutmix=True)]
    )
    assert table.rows[-1].name == "\\textbf{3PNet (harness, best of 1) [ga-cutmix]}"
    assert table.rows[-2].name == "\\textbf{3PNet + CutMix (Our)}"


def test_write_tables_and_compile(tmp_path):
    written = write_tables(tmp_path, [_record("3pnet", 40.0, 95.0)], load_reported())
    names = {p.name for p in written}
    assert {
        "val-semantickitti-sdata.tex",
        "pandaset-smalldata-mean-std.tex",
        "val-semantickitti-sdata.md",
    } <= names
    assert "27.8 (28.5$\\pm$" not in (tmp_path / "ablation-study.tex").read_text()
    ablation = (tmp_path / "ablation-study.md").read_text()
    # The default 3PNet (gate, skip, polar, no CutMix) fills the fifth row of Tab. 5.
    # Table mIoU: (95 + 17 x 10 + bicycle's cross at 0) / 19 = 13.9.
    assert "| ✓ | ✓ | ✓ |  |  | 13.9 (n=1) | 26.8 |" in ablation
    if shutil.which("pdflatex") is None:
        pytest.skip("pdflatex is not installed (Debian: texlive-latex-base texlive-latex-extra)")
    main = tmp_path / "tables.tex"
    assert main.is_file()
    result = subprocess.run(
        ["pdflatex", "-interaction=nonstopmode", "-halt-on-error", main.name],
        cwd=tmp_path, capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert result.returncode == 0, result.stdout[-2000:]
    assert (tmp_path / "tables.pdf").stat().st_size > 1000


def test_bench_is_stored_and_rendered_in_tab7(toy_root, tmp_path, capsys):
    from harness.cli.main import main

    argv = ["bench", "--method", "waffleiron", "--split", "toy", "--root", str(toy_root), "--results", str(tmp_path),
            "--scans", "1", "--warmup", "1", "--quiet", "--set", "model.depth=2", "--set", "model.channels=8"]  # fmt: skip
    assert main(argv) == 0
    [path] = tmp_path.glob("bench/waffleiron/toy/*/cpu-*.json")
    import json

    record = json.loads(path.read_text())
    assert (
        record["scans"] == 1
        and record["model_ms_median"] > 0
        and record["preprocess_ms_median"] > 0
    )
    from harness.report.small_tables import inference_rows

    # A toy bench with a depth-2 model is not the plan's Tab. 7 row (kitti_small, default).
    rows = inference_rows(load_reported(), [record]).rows
    assert [r[1] for r in rows] == ["–"] * 4
    # The same record as if measured on kitti_small with the defaults, on two devices: one
    # line each, labelled with its own device, the latest record of each device.
    mine = dict(
        record, split="kitti_small", variant="default", model_ms_median=7.0, finished_at="1"
    )
    later = dict(mine, model_ms_median=5.0, finished_at="2")
    gpu = dict(
        mine, model_ms_median=3.0, environment={"device": "cuda:0", "cuda_device": "NVIDIA H100"}
    )
    rows = inference_rows(load_reported(), [mine, later, gpu]).rows
    waffle = [r for r in rows if r[0] == "WaffleIron"]
    assert waffle == [
        ["WaffleIron", "3.0", "NVIDIA H100", "250"],
        ["WaffleIron", "5.0", "cpu", "250"],
    ]
    assert rows[1][1] == "–"  # the merged-layer WaffleIron has no harness twin
    # Damaged bench records: each one `skipped:` line, the intact one read (were tracebacks,
    # and a hand-edited median was taken as measured).
    edited = dict(record, model_ms_median=record["model_ms_median"] / 10)
    elsewhere = tmp_path / "bench/3pnet/toy" / path.parent.name
    for name, text in [("empty", "{}"), ("list", "[]"), ("cut", path.read_text()[:40]),
                       ("edited", json.dumps(edited))]:  # fmt: skip
        (path.parent / f"{name}.json").write_text(text)
    elsewhere.mkdir(parents=True)
    (elsewhere / "moved.json").write_text(path.read_text())
    import warnings

    from harness.errors import SkippedRecord
    from harness.run.bench import load_bench_records

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        assert [b["record_path"] for b in load_bench_records(tmp_path)] == [str(path)]
    skipped = "\n".join(str(w.message) for w in caught if w.category is SkippedRecord)
    assert skipped.count("skipped: ") == 5 == len(caught), skipped
    assert "its median" in skipped and "not this folder" in skipped and "a JSON list" in skipped


def test_marks_rank_the_printed_values():
    # 0.04 prints as 0.0: never marked; 45.04 and 45.02 both print 45.0: a tie, both bold.
    assert column_marks([0.04, 0.02, None]) == ["", "", ""]
    assert column_marks([45.04, 45.02, 30.0, 0.04]) == ["best", "best", "second", ""]


def test_a_single_run_prints_no_spread():
    one = [_record("3pnet", 30.0, 40.0)]
    two = one + [_record("3pnet", 32.0, 44.0, seed=1)]
    table = table_from_runs("val-semantickitti-sdata", load_reported(), one, statistic="mean")
    [row] = [r for r in table.rows if not r.reported]
    assert row.miou_spread is None and row.spread is None
    assert "\\pm" not in "".join(render_cells(table)[table.rows.index(row)])
    table = table_from_runs("val-semantickitti-sdata", load_reported(), two, statistic="mean")
    [row] = [r for r in table.rows if not r.reported]
    # car 40 and 44: std sqrt(((40 - 42)^2 + (44 - 42)^2) / 1) = 2.83
    car = table.classes.index("car")
    assert round(row.spread[car], 2) == 2.83 and row.values[car] == 42.0


def test_marks_ties_all_marked_and_second_needs_two_values():
    assert column_marks([50.0, 50.0, 40.0, 40.0, 30.0]) == ["best", "best", "second", "second", ""]
    assert column_marks([12.0]) == ["best"]
    assert column_marks([None, 7.5, None, 2.5]) == ["", "best", "", "second"]
    assert column_marks([None, None]) == ["", ""]
    assert column_marks([]) == []


def test_cells_by_hand():
    assert _format(None, "best") == "\\xmark"  # a cross is never marked
    assert _format(12.345, "") == "12.3"
    assert _format(12.35, "best") == "\\textbf{12.3}"  # 12.35 is 12.3499.. as a float
    assert _format(7.0, "second") == "\\underline{7.0}"
    assert _format(7.04, "second", 0.26) == "\\underline{7.0$\\pm$0.3}"
    assert _format(7.0, "", 0.0) == "7.0$\\pm$0.0"


def test_table_values_cross_only_where_absent_from_training():
    flags = {
        "car": {"in_train": True, "in_eval_truth": True, "predicted": True},
        "bus": {"in_train": False, "in_eval_truth": True, "predicted": False},
        # trained on, but no point of it in the evaluation truth nor predicted: IoU undefined,
        # printed as 0 (not a cross: the class was learnable)
        "van": {"in_train": True, "in_eval_truth": False, "predicted": False},
    }
    scores = {"iou": {"car": 81.25, "bus": 3.0, "van": None}, "class_flags": flags}
    assert table_values(scores, ["van", "car", "bus"]) == [0.0, 81.25, None]


def test_table_miou_is_the_mean_of_the_printed_cells():
    # Cells print 10.0, 20.0 (19.96), 0.0 (0.03) and a cross: (10 + 20 + 0 + 0) / 4 = 7.5,
    # not the mean of the unrounded values, 7.4975.
    assert table_miou([10.0, 19.96, 0.03, None]) == pytest.approx(7.5, abs=1e-12)
    assert table_miou([33.33, 33.33, 33.34]) == pytest.approx(33.3, abs=1e-12)  # not 33.33..


def test_the_frnet_row_follows_the_reported_one():
    table = table_from_runs(
        "val-semantickitti-sdata", load_reported(), [_record("frnet", 25.0, 80.0)], "best"
    )
    names = [r.name for r in table.rows]
    harness = names.index("FRNet (harness, best of 1)")
    assert names[harness - 1] == "FRNet \\citep{xu2023frnet}"
