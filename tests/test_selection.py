"""One selection rule: which run set fills which row (issue 10, findings 1, 3 and 6)."""

import pytest

from harness.report.selection import (
    RowSpec,
    SelectionError,
    find,
    part_scores,
    run_set_key,
    run_sets,
    select,
    trained_on_validation,
)
from harness.report.tables import load_reported, table_from_runs

CLASSES = load_reported()["per_class"]["pandaset-smalldata"]["classes"]


def _scores(miou: float, classes=CLASSES) -> dict:
    """Every class at `miou` except the first, absent from training (a \\xmark)."""
    iou = dict.fromkeys(classes, miou)
    flags = {
        c: {"in_train": c != classes[0], "in_eval_truth": True, "predicted": True} for c in classes
    }
    return {"miou_all": miou, "miou_present": miou, "iou": iou, "class_flags": flags}


def _run(method, variant, digest, seed, val, test=None, split="pandaset_small", classes=CLASSES):
    parts = {"val": _scores(val, classes)} | (
        {"test": _scores(test, classes)} if test is not None else {}
    )
    return {
        "method": method, "split": split, "variant": variant, "seed": seed, "repeat": seed,
        "run_set": {"digest": digest, "data_digest": "feedbeef0000"}, "config_hash": "c",
        "classes": classes, "eval_part": "val", **parts["val"], "parts": parts,
    }  # fmt: skip


def test_other_variants_never_fill_the_default_row():
    # Finding 1: five no-gate runs outnumber two default runs; the default row keeps its own.
    records = [_run("3pnet", "no-gate", "aaaa1111", s, 50.0, 50.0) for s in range(5)]
    records += [_run("3pnet", "default", "bbbb2222", s, 20.0 + s, 10.0) for s in range(2)]
    chosen = select(records, RowSpec("3pnet", "pandaset_small"))
    assert chosen.digest == "bbbb2222" and chosen.n == 2
    table = table_from_runs("pandaset-smalldata", load_reported(), records)
    harness = [r for r in table.rows if not r.reported]
    assert [r.name for r in harness] == ["\\textbf{3PNet (harness, best of 2)}"] * 2
    assert "3pnet/default [bbbb2222], 2 seeds" in table.note


def test_two_run_sets_of_one_row_are_an_error_listing_both_and_choose_picks_one():
    records = [
        _run("waffleiron", "default", "aaaa1111", 0, 30.0),
        _run("waffleiron", "default", "cccc3333", 1, 31.0),
    ]
    spec = RowSpec("waffleiron", "pandaset_small")
    with pytest.raises(SelectionError) as error:
        find(records, spec)
    message = str(error.value)
    assert "aaaa1111" in message and "cccc3333" in message and "--choose" in message
    assert find(records, spec, choose=["ccc"]).digest == "cccc3333"
    assert find(records, RowSpec("waffleandrange", "pandaset_small")) is None
    with pytest.raises(SelectionError, match="no finished run set"):
        select(records, RowSpec("waffleiron", "pandaset_small", "ga-cutmix"))


def test_best_of_n_is_chosen_on_validation_and_test_comes_from_the_same_run():
    # Finding 3: seed 0 is best on test, seed 1 on validation: the test half shows seed 1's test.
    records = [
        _run("3pnet", "default", "d", 0, val=30.0, test=60.0),
        _run("3pnet", "default", "d", 1, val=40.0, test=20.0),
    ]
    [run_set] = run_sets(records)
    assert run_set.best_run()["seed"] == 1
    table = table_from_runs("pandaset-smalldata", load_reported(), records)
    val_row, test_row = [r for r in table.rows if not r.reported]
    assert (val_row.block, test_row.block) == ("validation", "test")
    assert val_row.values[1:] == [40.0] * (len(CLASSES) - 1)
    assert test_row.values[1:] == [20.0] * (len(CLASSES) - 1)
    # Finding 6: the first class is a cross and counts 0 in the printed mIoU.
    assert test_row.values[0] is None
    assert test_row.miou == pytest.approx(20.0 * (len(CLASSES) - 1) / len(CLASSES))


def test_small_tables_take_one_run_set_per_cell():
    from harness.report.small_tables import ablation_rows, reproduction_rows

    kitti = load_reported()["per_class"]["val-semantickitti-sdata"]["classes"]
    records = [
        _run("3pnet", "no-polar", "e1", s, 26.0 + s, split="kitti_small", classes=kitti)
        for s in range(3)
    ]
    # Another run set of the same variant (other epochs): Tab. 5 refuses to pool them.
    other = [_run("3pnet", "no-polar", "e2", 9, 90.0, split="kitti_small", classes=kitti)]
    rows = ablation_rows(load_reported(), records).rows
    per_class = (len(kitti) - 1) / len(kitti)  # one cross among the classes
    assert rows[3][5] == f"{28.0 * per_class:.1f} ({27.0 * per_class:.1f}±{per_class:.1f}, n=3)"
    with pytest.raises(SelectionError, match="2 run sets fit"):
        ablation_rows(load_reported(), records + other)
    [row] = reproduction_rows(load_reported(), records).rows
    assert row[:4] == ["ablation-study", "row 4 (no-polar)", "26.2", f"{28.0 * per_class:.1f}"]
    assert row[8].startswith("consistent with best of 5")  # 26.2 within the runs' noise


def test_a_run_set_trained_on_validation_is_never_chosen_or_scored_on_it():
    # Its validation scores are training scores: best-of-N, tables and export refuse them.
    records = [_run("3pnet", "trainval", "cccc3333", s, 90.0 + s, None) for s in range(2)]
    for r in records:
        r["config"] = {"train": {"trainval": True}}
    [run_set] = run_sets(records)
    with pytest.raises(SelectionError, match="trained on train \\+ val"):
        run_set.best_run()
    with pytest.raises(SelectionError, match="training scores"):
        run_set.scores("val")


def test_a_run_without_validation_scores_is_an_error_not_a_crash():
    records = [
        _run("3pnet", "default", "dddd4444", 0, 10.0),
        _run("3pnet", "default", "dddd4444", 1, 20.0),
    ]
    del records[1]["parts"]["val"]
    [run_set] = run_sets(records)
    with pytest.raises(SelectionError, match="some runs have no val scores"):
        run_set.best_run()


def test_run_sets_of_two_protocols_are_listed_with_their_protocol():
    # After an upgrade, the old code's runs (written before run sets carried a protocol
    # version: protocol 1) and the new code's fit one row; the error tells them apart.
    old = [_run("3pnet", "default", "aaaa1111", s, 30.0) for s in range(2)]
    new = [_run("3pnet", "default", "bbbb2222", s, 31.0) for s in range(3)]
    for record in new:
        record["run_set"]["protocol_version"] = 2
    with pytest.raises(SelectionError) as error:
        find(old + new, RowSpec("3pnet", "pandaset_small"))
    message = str(error.value)
    assert "aaaa1111 (2 seeds, data feedbeef, protocol 1," in message
    assert "bbbb2222 (3 seeds, data feedbeef, protocol 2," in message
    assert find(old + new, RowSpec("3pnet", "pandaset_small"), ["bbbb"]).n == 3


def _hand_run(seed: int, confusion) -> dict:
    """A run of three classes, truck absent from training (a \\xmark) but in the truth."""
    from tests.conftest import scores_of

    scores = scores_of(confusion, ("car", "road", "truck"), (5, 5, 0))
    return {"method": "3pnet", "split": "toy", "variant": "default", "seed": seed, "repeat": seed,
            "run_set": {"digest": "d"}, "config_hash": "c", "classes": ["car", "road", "truck"],
            "eval_part": "val", **scores, "parts": {"val": scores}}  # fmt: skip


def test_best_of_n_is_the_best_by_the_tables_own_miou():
    """Run A learned nothing but happened to hit every truck point; by hand: A's cells are car
    1 / 3 = 33.3, road 33.3, truck \\xmark, its table mIoU (33.3 + 33.3 + 0) / 3 = 22.2 while
    its miou_all, the truck's 100 counted, is 55.6; B's cells car 3 / 5 = 60.0, road 3 / 10 =
    30.0, truck \\xmark: table mIoU 30.0, miou_all 30.0. The table's best of 2 is B."""
    from harness.report.stats import group_summary, runs_table

    a = _hand_run(0, [[1, 1, 0], [1, 1, 0], [0, 0, 5]])
    b = _hand_run(1, [[3, 1, 0], [1, 3, 0], [0, 5, 0]])
    assert a["miou_all"] > b["miou_all"]
    [run_set] = run_sets([a, b])
    assert run_set.best_run()["seed"] == 1
    table = runs_table([a, b])
    assert table["miou"].round(4).tolist() == [22.2, 30.0]
    [summary] = group_summary(table).itertuples()
    assert (summary.best, round(summary.mean, 4)) == (30.0, 26.1)


def test_row_specs_name_and_fit_their_run_sets():
    from harness.report.selection import RunSet

    assert str(RowSpec("3pnet", "toy")) == "3pnet on toy, variant default"
    assert str(RowSpec("3pnet", "toy", None)) == "3pnet on toy, any variant"
    default, other = RunSet("3pnet", "toy", "default", "d1"), RunSet("3pnet", "toy", "ci", "d2")
    assert RowSpec("3pnet", "toy").fits(default) and not RowSpec("3pnet", "toy").fits(other)
    assert RowSpec("3pnet", "toy", None).fits(other)
    assert not RowSpec("3pnet", "kitti_small", None).fits(other)
    assert not RowSpec("waffleiron", "toy", None).fits(other)


def test_run_set_description_and_keys_by_hand():
    one = _run("3pnet", "ci", "0123456789abcdef", 0, 10.0)
    [run_set] = run_sets([one])
    assert run_set.describe() == "3pnet/ci [01234567], 1 seed, data feedbeef"
    assert run_sets([one, _run("3pnet", "ci", "0123456789abcdef", 1, 11.0)])[0].describe() == (
        "3pnet/ci [01234567], 2 seeds, data feedbeef"
    )
    # A record before run sets: its config hash is its digest, its variant "unnamed".
    old = {"method": "m", "split": "s", "config_hash": "cafe", "seed": 0}
    assert run_set_key(old) == ("m", "s", "unnamed", "cafe")
    [legacy] = run_sets([old])
    assert legacy.data_digest == "?" and legacy.describe() == "m/unnamed [cafe], 1 seed, data ?"
    assert run_set_key({"method": "m", "split": "s"}) == ("m", "s", "unnamed", "?")


def test_run_sets_are_sorted_and_their_runs_by_repeat_then_seed():
    records = [
        _run("waffleiron", "default", "b2", 5, 10.0),
        _run("3pnet", "default", "z9", 2, 10.0),
        _run("3pnet", "default", "a1", 1, 10.0),
        _run("3pnet", "default", "a1", 0, 10.0),
    ]
    records[3]["repeat"] = 1  # the same repeat as seed 1: the seed decides
    sets = run_sets(records)
    assert [(s.method, s.digest, s.n) for s in sets] == [
        ("3pnet", "a1", 2), ("3pnet", "z9", 1), ("waffleiron", "b2", 1),
    ]  # fmt: skip
    assert [r["seed"] for r in sets[0].runs] == [0, 1]


def test_part_scores_with_and_without_parts():
    run = _run("3pnet", "default", "d", 0, val=30.0, test=20.0)
    assert part_scores(run, "test")["miou_all"] == 20.0 and part_scores(run, "train") is None
    flat = {"eval_part": "test", "miou_all": 5.0}  # a record before parts
    assert part_scores(flat, "test") is flat and part_scores(flat, "val") is None
    assert part_scores({"miou_all": 5.0}, "val")["miou_all"] == 5.0  # val by default
    [run_set] = run_sets([run, _run("3pnet", "default", "d", 1, val=31.0)])
    assert run_set.scored_on("val") and not run_set.scored_on("test")
    assert [s["miou_all"] for s in run_set.scores("val")] == [30.0, 31.0]
    assert not trained_on_validation(run)
    assert trained_on_validation({"config": {"train": {"trainval": True}}})


def test_choose_keeps_every_candidate_when_no_prefix_matches():
    records = [_run("3pnet", "default", "aaaa", 0, 1.0), _run("3pnet", "default", "bbbb", 0, 1.0)]
    spec = RowSpec("3pnet", "pandaset_small")
    with pytest.raises(SelectionError, match="2 run sets fit"):
        find(records, spec, choose=["cccc"])
    assert find(records, spec, choose=["cccc", "bb"]).digest == "bbbb"
    with pytest.raises(SelectionError) as error:
        select(records, RowSpec("3pnet", "kitti_small"))
    assert str(error.value) == (
        "3pnet on kitti_small, variant default: no finished run set; run sets of 3pnet on "
        "kitti_small: none"
    )
    records[0]["finished_at"] = "2026-01-02T03:04:05"
    with pytest.raises(SelectionError) as error:
        find(records, spec)
    assert "default aaaa (1 seeds, data feedbeef, protocol 1, last 2026-01-02T03:04:05)" in str(
        error.value
    )
    assert "default bbbb (1 seeds, data feedbeef, protocol 1, last ?)" in str(error.value)


def test_select_chooses_and_names_the_other_run_sets_of_its_method_and_split():
    records = [_run("3pnet", "default", "aaaa", 0, 1.0), _run("3pnet", "default", "bbbb", 0, 1.0)]
    records.append(_run("3pnet", "ci", "cccc", 0, 1.0))
    records.append(_run("waffleiron", "ga-cutmix", "dddd", 0, 1.0))
    assert select(records, RowSpec("3pnet", "pandaset_small"), choose=["bb"]).digest == "bbbb"
    with pytest.raises(SelectionError) as error:
        select(records, RowSpec("3pnet", "pandaset_small", "no-gate"))
    message = str(error.value)
    assert message.startswith(
        "3pnet on pandaset_small, variant no-gate: no finished run set; run sets of 3pnet on "
        "pandaset_small: ci cccc (1 seeds, "
    )
    assert "; default aaaa (1 seeds" in message and "; default bbbb (1 seeds" in message
    assert "dddd" not in message  # another method's run sets are not listed


def test_runs_without_a_repeat_come_first_and_copies_of_a_seed_by_finish_time():
    legacy = _run("3pnet", "default", "d", 7, 1.0)
    del legacy["repeat"]  # written before repeats were stored
    later = dict(_run("3pnet", "default", "d", 0, 2.0), finished_at="2026-02-01")
    unknown = _run("3pnet", "default", "d", 0, 3.0)  # the same seed, no finish time
    [run_set] = run_sets([later, unknown, legacy])
    assert [r["miou_all"] for r in run_set.runs] == [1.0, 3.0, 2.0]


def test_the_error_for_two_run_sets_in_full():
    # Two records before run sets (no run_set: protocol 1, digest = config hash).
    old = [
        {"method": "m", "split": "s", "config_hash": h, "seed": 0, "finished_at": t}
        for h, t in (("h1", "2026-01-01"), ("h2", ""))
    ]
    with pytest.raises(SelectionError) as error:
        find(old, RowSpec("m", "s", None))
    assert str(error.value) == (
        "m on s, any variant: 2 run sets fit (unnamed h1 (1 seeds, data ?, protocol 1, last "
        "2026-01-01); unnamed h2 (1 seeds, data ?, protocol 1, last ?)); pick one with --choose "
        "DIGEST (a digest prefix) or --variant, or move the others' folders out of the results "
        "folder"
    )


def test_training_scores_error_says_how_to_export():
    records = [_run("3pnet", "trainval", "t", 0, 90.0)]
    records[0]["config"] = {"train": {"trainval": True}}
    with pytest.raises(
        SelectionError,
        match=r"export one of its runs with --seed, and keep such runs in their own --results folder$",
    ):
        run_sets(records)[0].scores("val")
