"""Label-efficiency curves: nested draws, sizes, the subset as part of the run set, the curve's
table, per-class view and figure from hand-made records, and one tiny curve on the toy split."""

from __future__ import annotations

import dataclasses
import hashlib
import random

import pytest

from harness.cli.main import main
from harness.data.dataset import part_frames
from harness.data.splits import Subset, load_split
from harness.data.subsets import (
    SubsetPlan,
    draw_order,
    draw_seed,
    draw_subsets,
    parse_sizes,
    with_subset,
)
from harness.errors import ConfigError, DataError
from harness.report.curve import (
    CurveSpec,
    classes_table,
    curve_axes,
    curve_points,
    curve_table,
    spread_name,
    write_curve,
)
from harness.report.selection import SelectionError
from harness.run.identity import data_fingerprint, split_content
from tests.conftest import scores_of

TOY_TRAIN = [f"00/{i:06d}" for i in range(16)]  # the toy split's training part


def test_draws_are_nested_within_one_draw_index(toy_root):
    split = load_split("toy")
    subsets = draw_subsets(split, toy_root, SubsetPlan("train", "frames", (2, 5, 11, 16), 3))
    for draw in range(3):
        chain = [set(subsets[size, draw].frames) for size in (2, 5, 11)]
        assert [len(c) for c in chain] == [2, 5, 11]
        assert chain[0] < chain[1] < chain[2] < set(subsets[16, 0].frames) == set(TOY_TRAIN)
        # kept frames stay in the part's own order
        assert list(subsets[5, draw].frames) == sorted(subsets[5, draw].frames)
    assert (16, 1) not in subsets and (16, 2) not in subsets  # the whole part is drawn once
    # three draws of 5 frames out of 16 that are all equal: a broken seed, not chance
    assert len({subsets[5, d].frames for d in range(3)}) > 1


def test_a_draw_equal_to_an_earlier_one_of_its_size_is_left_out(toy_root):
    """15 of the 16 toy frames: 16 possible subsets, one per frame left out. Eight draws
    leave out the frames draw_order puts last (its own SHA-256 order, recomputed here);
    a frame left out twice is one subset, trained once."""
    split = load_split("toy")
    plan = SubsetPlan("train", "frames", (15,), 8)
    subsets = draw_subsets(split, toy_root, plan)
    left_out = {}
    for draw in range(8):
        seed = draw_seed(split, "train", "frames", draw)
        last = max(
            TOY_TRAIN, key=lambda u: (hashlib.sha256(f"{seed}\x1f{u}".encode()).hexdigest(), u)
        )
        left_out.setdefault(last, draw)  # the first draw that leaves this frame out
    assert len(left_out) < 8  # the toy's draws do repeat one (else this test shows nothing)
    assert sorted(d for _, d in subsets) == sorted(left_out.values())
    for frame, draw in left_out.items():
        assert set(subsets[15, draw].frames) == set(TOY_TRAIN) - {frame}


def test_a_draw_is_the_sha256_order_of_its_seed(toy_root):
    split = load_split("toy")
    subsets = draw_subsets(split, toy_root, SubsetPlan("train", "frames", (4,), 2))
    for draw in range(2):
        # the seed: SHA-256 of the names, its first 4 bytes little-endian, 31 bits
        text = "\x1f".join(["0", "subset", "toy", "train", "frames", str(draw)])
        seed = int.from_bytes(hashlib.sha256(text.encode()).digest()[:4], "little") & 0x7FFFFFFF
        assert subsets[4, draw].seed == seed
        ranked = sorted(TOY_TRAIN, key=lambda u: hashlib.sha256(f"{seed}\x1f{u}".encode()).digest())
        assert subsets[4, draw].frames == tuple(sorted(ranked[:4]))
    shuffled = TOY_TRAIN[:]
    random.Random(1).shuffle(shuffled)
    assert draw_order(shuffled, 99) == draw_order(TOY_TRAIN, 99)  # not the listing's order


def test_draws_by_sequences_keep_whole_sequences(toy_root, tmp_path):
    path = tmp_path / "two.yaml"
    path.write_text(
        "name: two\ndataset: semantickitti\ndescription: both toy sequences\n"
        'parts:\n  train: {sequences: ["00", "01"], scans: 24}\n'
    )
    split = load_split(path)
    subsets = draw_subsets(split, toy_root, SubsetPlan("train", "sequences", (1, 2), 2))
    firsts = []
    for draw in range(2):
        text = "\x1f".join(["0", "subset", "two", "train", "sequences", str(draw)])
        seed = int.from_bytes(hashlib.sha256(text.encode()).digest()[:4], "little") & 0x7FFFFFFF
        first = min(["00", "01"], key=lambda u: hashlib.sha256(f"{seed}\x1f{u}".encode()).digest())
        firsts.append(first)
        scans = {"00": 16, "01": 8}[first]
        if firsts.count(first) == 1:
            assert subsets[1, draw].frames == tuple(f"{first}/{i:06d}" for i in range(scans))
        else:  # the same sequence as draw 0: the same subset, trained once
            assert (1, draw) not in subsets
    assert len(subsets[2, 0].frames) == 24 and (2, 1) not in subsets
    assert parse_sizes(["0.5", "2"], 2, "sequences") == (1, 2)


def test_every_method_gets_the_same_draws(toy_root, tmp_path, monkeypatch):
    import harness.run.curve as curve
    import harness.run.provenance as provenance
    import harness.run.sharing as sharing

    monkeypatch.setattr(provenance, "git_commit", lambda: "abc123")  # a clean checkout
    asked = []
    monkeypatch.setattr(
        sharing, "run_repeats", lambda request, on_outcome=None: asked.append(request) or []
    )
    plans = []
    for methods in (("3pnet", "waffleiron"), ("waffleiron",)):
        request = curve.CurveRequest("toy", methods, ("4", "0.5"), 2, toy_root, tmp_path / "r")
        spec, runs, root = curve.plan_curve(request)
        plans.append(spec.subsets)
        with pytest.raises(Exception, match="no finished runs after the curve"):
            curve.run_curve(request, spec, runs, root, tmp_path / "out")
    assert plans[0] == plans[1]  # the methods asked for change no draw
    first = asked[:8]  # 2 sizes x 2 draws x 2 methods
    by_method = {m: [r.subset for r in first if r.method == m] for m in ("3pnet", "waffleiron")}
    assert by_method["3pnet"] == by_method["waffleiron"] and len(by_method["3pnet"]) == 4
    assert [r.subset.size for r in first[::2]] == [4, 4, 8, 8]  # smallest first


def test_the_steps_schedule_scales_epochs_by_part_over_subset(toy_root, tmp_path):
    from harness.run.curve import CurveRequest, plan_curve

    request = CurveRequest("toy", ("waffleiron",), ("3", "4", "16"), 1, toy_root, tmp_path,
                           variant="ci", schedule="steps")  # fmt: skip
    spec, runs, _ = plan_curve(request)
    # ci trains 6 epochs on the 16 scans: 96 scan visits; 3 scans: ceil(6 * 16 / 3) = 32;
    # its warm-up of 1 epoch (16 scans) becomes 16 / 3 = 5.333 epochs of 3 scans
    assert [(r.subset.size, r.overrides, r.variant) for r in runs] == [
        (3, ("train.epochs=32", "optim.warmup_epochs=5.333"), "ci+warmup_epochs-5.333+epochs-32"),
        (4, ("train.epochs=24", "optim.warmup_epochs=4.0"), "ci+warmup_epochs-4.0+epochs-24"),
        (16, (), "ci"),
    ]
    assert spec.variant_of("waffleiron", runs[0].subset) == "ci+warmup_epochs-5.333+epochs-32"
    plain, _, _ = plan_curve(dataclasses.replace(request, schedule="epochs"))
    assert {plain.variant_of("waffleiron", s) for s in plain.subsets} == {"ci"}
    with pytest.raises(ConfigError, match="--schedule: 'iterations' is not one of"):
        plan_curve(dataclasses.replace(request, schedule="iterations"))
    # Subsets of the validation part would shrink what is scored, not what is trained.
    with pytest.raises(ConfigError, match="--part val: waffleiron trains on train;"):
        plan_curve(dataclasses.replace(request, part="val", sizes=("3",)))


def test_sizes_as_counts_and_fractions():
    assert parse_sizes(["8", "0.25"], 16) == (4, 8)
    assert parse_sizes(["1.0", ".5"], 5) == (3, 5)  # 2.5 rounds up to 3
    assert parse_sizes(["0.125", "12", "24", "48"], 48) == (6, 12, 24, 48)


@pytest.mark.parametrize(
    "sizes, message",
    [
        (["0"], "'0': a subset needs at least one of the frames"),
        (["17"], "'17' is more than the part's 16 frames"),
        (["8", "0.5"], "'8' and '0.5' are both 8 frames: each size once"),
        (["4", "4"], "'4' and '4' are both 4 frames"),
        (["0.01"], "fraction '0.01' of the part's 16 frames is 0 frames"),
        (["1.5"], "fraction '1.5' must be above 0 and at most 1"),
        (["-3"], "'-3' is neither a count"),
        (["six"], "'six' is neither a count"),
        ([], "give at least one size"),
    ],
)
def test_bad_sizes_are_refused(sizes, message):
    with pytest.raises(ConfigError, match=message.replace(".", r"\.")):
        parse_sizes(sizes, 16)


def test_the_subset_is_part_of_the_split_content_and_the_data_fingerprint(toy_root):
    split = load_split("toy")
    assert "subset" not in split_content(split)  # whole splits keep their digests
    subset = Subset("train", "frames", 3, 0, 7, ("00/000001", "00/000004", "00/000009"))
    small = with_subset(split, subset)
    assert [f"{f.sequence}/{f.frame}" for f in part_frames(small, toy_root, ("train",))] == list(
        subset.frames
    )
    assert part_frames(small, toy_root, ("val",)) == part_frames(split, toy_root, ("val",))
    whole = data_fingerprint(split, toy_root, ("train", "val"))
    mine = data_fingerprint(small, toy_root, ("train", "val"))
    assert (whole["train"]["scans"], mine["train"]["scans"]) == (16, 3)
    assert whole["train"]["content"] != mine["train"]["content"] and whole["val"] == mine["val"]
    assert split_content(small)["subset"]["frames"] == subset.frames
    other = dataclasses.replace(subset, frames=("00/000001", "00/000004", "00/000010"))
    assert split_content(with_subset(split, other)) != split_content(small)
    absent = dataclasses.replace(subset, frames=("00/000001", "07/000004"))
    with pytest.raises(DataError, match=r"frames \['07/000004'\] are not in its part train"):
        part_frames(with_subset(split, absent), toy_root, ("train",))
    with pytest.raises(ConfigError, match="has no part 'training'"):
        with_subset(split, dataclasses.replace(subset, part="training"))


# Hand-made runs on two classes. P1: car 50/(50+0+50) = 50 %, road 50/(50+0+50) = 50 %.
# P2: car 80/(80+10+10) = 80 %, road 80 %. With road absent from training, its cell is ✗.
P1, P2 = [[50, 0], [50, 50]], [[80, 10], [10, 80]]


def _subset(size: int, draw: int) -> Subset:
    frames = tuple(f"00/{i:02d}" for i in range(size + draw))[-size:]  # nested enough to differ
    return Subset("train", "frames", size, draw, 100 + draw, frames)


def _record(
    method: str, subset: Subset, confusion, road_in_train: bool, seed: int = 1, digest=None
):
    scores = scores_of(confusion, train=(5, 5 if road_in_train else 0))
    digest = digest or f"{method}-{subset.size}-{subset.draw}"
    return {"method": method, "split": "toy", "variant": "default", "seed": seed,
            "run_set": {"digest": digest}, "classes": ["car", "road"], **scores,
            "parts": {"val": scores}, "subset": dataclasses.asdict(subset)}  # fmt: skip


def _hand_made():
    spec = CurveSpec("toy", ("waffleiron", "3pnet"), "default",
                     tuple(_subset(s, d) for s in (1, 2) for d in (0, 1)))  # fmt: skip
    records = [
        _record("waffleiron", _subset(1, 0), P1, road_in_train=False),  # 50, ✗ -> 25
        _record("waffleiron", _subset(1, 1), P1, road_in_train=True),  # 50, 50 -> 50
        _record("waffleiron", _subset(2, 0), P2, road_in_train=True),  # 80
        _record("waffleiron", _subset(2, 1), P2, road_in_train=True),  # 80
        _record("3pnet", _subset(2, 0), P1, road_in_train=True),  # 50; its other draws: not run
        # another draw's run (other frames) is not one of the curve's
        _record("waffleiron", Subset("train", "frames", 1, 0, 100, ("00/05",)), P2, True),
    ]
    return spec, records


def test_the_curve_table_from_hand_made_records():
    spec, records = _hand_made()
    table = curve_table(spec, curve_points(records, spec))
    assert table.header == ["method", "1 scans", "2 scans"]
    # size 1: 25 and 50, mean 37.5, std sqrt(2 * 12.5^2 / 1) = 17.68
    assert table.rows == [
        ["WaffleIron", "37.5 ± 17.7 (n=2)", "80.0 ± 0.0 (n=2)"],
        ["3PNet", "–", "50.0 (n=1)"],
    ]
    assert "Missing: 3PNet at 1: 0 of 2 draws; 3PNet at 2: 1 of 2 draws." in table.note


def test_the_per_class_view_shows_classes_that_appear_with_the_size():
    spec, records = _hand_made()
    table = classes_table(spec, curve_points(records, spec))
    # car is in every draw's training labels: not shown; road lacks in draw 0 of size 1
    assert table.rows == [
        ["road", "in training", "1/2 draws", "2/2 draws"],
        ["road", "WaffleIron", "25.0", "80.0"],  # (✗ = 0 + 50) / 2; 80
        ["road", "3PNet", "–", "50.0"],
    ]
    only_absent = [_record("waffleiron", _subset(1, d), P1, road_in_train=False) for d in (0, 1)]
    only_absent += [_record("waffleiron", _subset(2, d), P1, road_in_train=d == 0) for d in (0, 1)]
    table = classes_table(spec, curve_points(only_absent, spec))
    assert table.rows[1] == ["road", "WaffleIron", "✗", "25.0"]


def test_a_record_whose_subset_was_edited_into_lists_is_no_draw():
    """A subset whose frames (or size) hold lists or mappings is another layout: the record
    is left off the curve like any other foreign layout, not a TypeError of the table."""
    spec, records = _hand_made()
    broken = []
    for value in ([["00/000000"]], [{"frame": "00/000000"}]):
        record = _record("3pnet", _subset(1, 0), P1, True)
        record["subset"] = {**record["subset"], "frames": value}
        broken.append(record)
    record = _record("3pnet", _subset(1, 1), P1, True)
    record["subset"] = {**record["subset"], "size": [1]}
    broken.append(record)
    table = curve_table(spec, curve_points(records + broken, spec))
    assert table.rows[1] == ["3PNet", "–", "50.0 (n=1)"]  # as without the edited records


def test_two_run_sets_of_one_draw_are_refused_naming_them():
    spec, records = _hand_made()
    records.append(_record("waffleiron", _subset(2, 1), P1, True, digest="rerun-with-new-code"))
    with pytest.raises(SelectionError, match="2 run sets fit"):
        curve_points(records, spec)
    assert len(curve_points(records, spec, choose=["rerun"])) == 4


def test_the_figure_and_files_from_hand_made_records(tmp_path):
    spec, records = _hand_made()
    ax = curve_axes(spec, curve_points(records, spec))
    assert ax.get_xscale() == "log"
    means = {
        line.get_label(): line.get_ydata().tolist()
        for line in ax.get_lines()
        if line.get_label()[0] != "_"
    }
    assert means == {"WaffleIron": [37.5, 80.0], "3PNet": [50.0]}
    # 3PNet's only point is one run: no marker of a spread and no band (not a zero-width one).
    markers = {line.get_color(): line.get_xdata().tolist() for line in ax.get_lines()
               if line.get_marker() == "o"}  # fmt: skip
    colours = {line.get_label(): line.get_color() for line in ax.get_lines()}
    assert markers[colours["WaffleIron"]] == [1.0, 2.0] and markers[colours["3PNet"]] == []
    band = ax.collections[1].get_paths()  # 3PNet's band: no polygon at all
    assert len(band) == 0
    # One seed per draw: the spread is over draws, and the title and note say so.
    assert "± std over draws, one training seed each" in ax.get_title()
    assert (
        "std is over draws, one training seed each"
        in curve_table(spec, curve_points(records, spec)).note
    )
    written = write_curve(tmp_path, records, spec)
    assert sorted(p.name for p in written) == sorted(
        ["curve.png", "curve.md", "curve.tex", "curve-classes.md", "curve-classes.tex", "draws.md"]
    )
    assert (tmp_path / "curve.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    tex = (tmp_path / "curve-classes.tex").read_text()
    assert "road & WaffleIron & 25.0 & 80.0 \\\\" in tex
    assert "37.5 $\\pm$ 17.7 (n=2)" in (tmp_path / "curve.tex").read_text()
    assert "- size 2 frames, draw 1, seed 101: 00/01, 00/02" in (tmp_path / "draws.md").read_text()


def test_the_spread_is_named_for_what_it_is_over():
    spec, records = _hand_made()
    seeds = [_record("waffleiron", _subset(2, 0), P2, True, seed=2)]  # a second seed, one draw
    assert spread_name(curve_points(records + seeds, spec)) == "seeds and draws"
    one_draw = CurveSpec("toy", ("waffleiron",), "default", (_subset(2, 0),))
    points = curve_points(records + seeds, one_draw)
    assert spread_name(points) == "seeds of one draw"
    single = curve_points([records[2]], one_draw)
    assert spread_name(single) == "nothing: single runs"


def test_a_tiny_curve_on_the_toy_split(toy_root, tmp_path, capsys, monkeypatch):
    import json

    import harness.run.provenance as provenance

    monkeypatch.setattr(provenance, "git_commit", lambda: "abc123")
    argv = ["curve", "--split", "toy", "--root", str(toy_root), "--methods", "waffleiron",
            "--variant", "ci", "--sizes", "2", "0.25", "--draws", "1", "--quiet",
            "--results", str(tmp_path / "r"), "--out", str(tmp_path / "out")]  # fmt: skip
    assert main(argv) == 0
    records = sorted(tmp_path.glob("r/runs/*/*/*/*/record.json"))
    assert len(records) == 2  # one run set per size
    stored = [json.loads(p.read_text()) for p in records]
    assert {len(r["subset"]["frames"]) for r in stored} == {2, 4}  # 0.25 of the 16 scans
    assert {r["run_set"]["data"]["train"]["scans"] for r in stored} == {2, 4}
    assert len({r["run_set"]["digest"] for r in stored}) == 2
    assert len({r["seed"] for r in stored}) == 1  # the repeat's seed: method, split, repeat
    table = (tmp_path / "out" / "curve.md").read_text()
    assert "| method | 2 scans | 4 scans |" in table
    for r in stored:  # the tables' mIoU: cells to one decimal, a class absent from training 0
        cells = [
            round(r["iou"][c] or 0.0, 1) if r["train_class_points"][c] else 0.0
            for c in r["classes"]
        ]
        assert f"{sum(cells) / len(cells):.1f} (n=1)" in table
    assert {r["train_class_points"]["truck"] for r in stored} == {0}  # the toy's ✗ class
    capsys.readouterr()
    assert main(argv) == 0  # a second call trains nothing
    assert "already finished" in capsys.readouterr().out
    # A --choose that picks no run set was ignored; now refused, the curve kept as it was.
    assert main(argv + ["--choose", "zzz"]) == 2
    assert "--choose 'zzz': no run set under" in capsys.readouterr().err
    assert (tmp_path / "out" / "curve.md").read_text() == table


def test_a_variant_that_sets_an_option_plans_a_curve(toy_root, tmp_path, monkeypatch):
    """A named variant may set a method's option; the curve names its runs as `harness run`
    does (harness/run/runner.py), the option checked against the method's dataclass."""
    from harness import variants
    from harness.run.curve import CurveRequest, plan_curve

    shipped = variants.known_variants()
    order = variants.Variant("augment-first", "", ("options.training_order=augment-first",))
    monkeypatch.setattr(variants, "known_variants", lambda: {**shipped, "augment-first": order})
    request = CurveRequest(
        "toy", ("3pnet",), ("3",), 1, toy_root, tmp_path, variant="augment-first"
    )
    _, runs, _ = plan_curve(request)
    assert [r.variant for r in runs] == ["augment-first"]


def test_seeds_and_repeats_together_are_refused(capsys):
    """Both set one value: given both, the last one won silently."""
    argv = ["curve", "--split", "toy", "--methods", "3pnet", "--sizes", "4"]
    for given in (["--seeds", "2", "--repeats", "3"], ["--seeds", "2", "--repeats", "1"]):
        with pytest.raises(SystemExit) as exc:
            main(argv + given)
        assert exc.value.code == 2
        assert "argument --repeats: not allowed with argument --seeds" in capsys.readouterr().err
