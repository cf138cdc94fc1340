"""`harness splits list | show | check`: the bundled splits and what a dataset folder holds of one."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from harness.cli.common import add, split_name


def _splits_list(args) -> int:
    from harness.data.splits import known_splits, load_split

    for name in known_splits():
        split = load_split(name)
        print(f"{name:<20} {split.dataset:<14} {split.description}")
    return 0


def _splits_show(args) -> int:
    from harness.data.splits import load_split

    split = load_split(args.name)
    if args.json:
        print(json.dumps(_split_dict(split), indent=2))
        return 0
    print(f"{split.name} ({split.dataset}) — {split.source}")
    print(f"  {split.description}")
    for part in split.parts.values():
        scans = f"{part.scans} scans" if part.scans is not None else "scan count not given"
        labelled = "" if part.labelled else ", unlabelled"
        frames = f" (frames {_shorten(list(part.frames))})" if part.frames is not None else ""
        print(f"  {part.name:<6} {scans}{labelled}: {' '.join(part.sequences)}{frames}")
    print(f"  classes ({len(split.classes)}): {', '.join(split.classes)}")
    print(
        f"  crop box: {split.crop_min} .. {split.crop_max} m (strictly inside); voxel {split.voxel_size} m"
    )
    print(f"  range image field of view: {split.range_fov_up}° .. {split.range_fov_down}°")
    print(f"  setup: {split.setup} (the methods' recipe for it, see `harness methods show`)")
    for note in split.notes:
        print(f"  note: {note}")
    return 0


def _split_dict(split) -> dict:
    from dataclasses import asdict

    data = asdict(split)
    data["parts"] = {k: asdict(v) for k, v in split.parts.items()}
    return data


def _splits_check(args) -> int:
    from harness.data.cache import default_cache_dir
    from harness.data.inventory import check_split
    from harness.data.splits import load_split

    split = load_split(args.name)
    laser_root = str(args.laser_root) if args.laser_root else None
    report = check_split(split, args.root, not args.quiet, laser_root, default_cache_dir())
    if args.json:
        print(json.dumps(report.to_dict(), indent=2))
        return 0 if report.ok else 1
    print(f"split {split.name} at {args.root}")
    for part in report.parts:
        expected = f" (expected {part.expected_scans})" if part.expected_scans is not None else ""
        print(f"  {part.part:<6} {part.scans} scans{expected} — {'ok' if part.ok else 'PROBLEMS'}")
        for seq in part.sequences:
            if seq.problem:
                print(f"    {seq.sequence}: {seq.problem}")
                continue
            print(f"    {seq.sequence}: {seq.scans} scans, {seq.labels} label files")
            if seq.missing_labels:
                print(f"      scans without labels: {_shorten(seq.missing_labels)}")
            if seq.unexpected_labels:
                print(f"      label files without a scan: {_shorten(seq.unexpected_labels)}")
            for problem in seq.bad_scans[:8]:
                print(f"      refused: {problem}")
            if len(seq.bad_scans) > 8:
                print(f"      ... {len(seq.bad_scans)} refused scans in all")
    absent = ", ".join(report.absent_from_train) or "none"
    print(f"  classes absent from the training part: {absent}")
    for problem in report.shared_scans[:8]:
        print(f"  shared between parts: {problem}")
    if len(report.shared_scans) > 8:
        print(f"  ... {len(report.shared_scans)} shared scans in all")
    for problem in report.near_scans[:8]:
        print(f"  warning, near-copy between parts: {problem}")
    if len(report.near_scans) > 8:
        print(f"  ... {len(report.near_scans)} near-copies in all")
    for note in split.notes:
        print(f"  note: {note}")
    if report.ok and not args.quiet:
        _print_input_shares(split, args.root)
    return 0 if report.ok else 1


def _volume_pipelines(split) -> dict:
    """The pipelines, at their recipe for `split`, of the methods whose input has a volume."""
    from harness.train.method import get_method, known_methods, resolve_config

    pipelines = {}
    for name in known_methods():
        method = get_method(name)
        if method.runs_itself:
            continue
        pipeline = method.pipeline(resolve_config(method, split, []), split)
        if hasattr(pipeline, "outside_points"):
            pipelines[name] = pipeline
    return pipelines


def _print_input_shares(split, root) -> None:
    from harness.data.measure import outside_shares, part_points

    pipelines = _volume_pipelines(split)
    for part in split.parts:
        scans = part_points(split, root, part)[0]
        for name, (action, share) in outside_shares(pipelines, scans).items():
            pipeline = pipelines[name]
            print(
                f"  {part:<6} {name}: {100 * share:.1f} % of the points outside its volume (it {action};"
                f" options.outside={pipeline.outside}: {pipeline.outside_scored})"
            )


def _image_size(text: str) -> tuple[int, int]:
    rows, sep, columns = text.lower().partition("x")
    if not (sep and rows.isdigit() and columns.isdigit() and int(rows) > 0 and int(columns) > 0):
        raise argparse.ArgumentTypeError(f"expected ROWSxCOLUMNS such as 64x2048, got {text!r}")
    return int(rows), int(columns)


def _splits_measure(args) -> int:
    import yaml

    from harness.data.measure import image_shown, measure_points, part_points, recipe_entry
    from harness.data.projections import Spherical
    from harness.data.splits import load_split

    split = load_split(args.name)
    scans, points, intensity, labels = part_points(split, args.root, args.part)
    shown = None
    if args.image is not None:
        sphere = Spherical(*args.image, split.range_fov_up, split.range_fov_down)
        shown = image_shown(scans, sphere)
    m = measure_points(
        args.part, len(scans), points, intensity, labels, tuple(split.classes), shown, args.image
    )
    entry = {split.dataset: recipe_entry(m)}
    if args.json:
        print(json.dumps({**m.__dict__, "recipe": {"datasets": entry}}, indent=2))
        return 0
    print(
        f"split {split.name} ({split.dataset}), part {m.part}: {m.scans} scans, {m.points} points"
    )
    over = (
        "every point"
        if m.image is None
        else f"the {len(shown)} pixels of {m.image[0]} x {m.image[1]} images"
    )
    print(f"  means and spreads over {over}")
    for channel, mean in m.means.items():
        print(f"  {channel:<10} mean {mean:10.4f}  spread {m.spreads[channel]:10.4f}")
    print("  class points: " + ", ".join(f"{k} {v}" for k, v in m.class_points.items()))
    print(f"  volume: horizontal range up to {m.range_max:g} m, z {m.height[0]:g} .. {m.height[1]:g} m"
          " (99 % of the range, 0.5-99.5 % of the height, rounded out to metres)")  # fmt: skip
    print("recipe values (a method's datasets: entry keeps the options it reads):")
    print(yaml.safe_dump({"datasets": entry}, sort_keys=False, default_flow_style=None), end="")
    return 0


def _shorten(items: list[str], limit: int = 8) -> str:
    return " ".join(items[:limit]) + (f" ... ({len(items)} in all)" if len(items) > limit else "")


def add_splits(commands) -> None:
    splits = commands.add_parser("splits", help="list, show and check the named splits")
    splits_cmd = splits.add_subparsers(dest="splits_command", required=True, metavar="ACTION")
    splits_cmd.add_parser("list", help="the bundled splits, one per line").set_defaults(
        func=_splits_list
    )
    show = splits_cmd.add_parser("show", help="sequences, classes, crop box and notes of one split")
    show.add_argument(
        "name",
        type=split_name,
        help="split name (see `harness splits list`) or path to a split YAML file",
    )
    show.add_argument("--json", action="store_true", help="print JSON")
    show.set_defaults(func=_splits_show)
    check = splits_cmd.add_parser(
        "check",
        help="count scans and labels on disk, report missing files and classes absent from"
        " training, and per method the share of each part's points its input drops or clips",
    )
    check.add_argument("name", type=split_name, help="split name or path to a split YAML file")
    check.add_argument("--root", required=True, type=Path, help="dataset root folder")
    check.add_argument(
        "--laser-root", type=Path, default=None,
        help="PandaSet only: the laser-id folder a run would get as data.laser_root, checked too",
    )  # fmt: skip
    check.add_argument("--json", action="store_true", help="print JSON")
    add(check, "quiet")
    check.set_defaults(func=_splits_check)
    measure = splits_cmd.add_parser(
        "measure",
        help="per-dataset values of a split's part for the recipes' datasets: sections: sensor"
        " means and spreads, class shares and counts, the volume (harness/data/measure.py),"
        " and those values in the recipes' format",
    )
    measure.add_argument("name", type=split_name, help="split name or path to a split YAML file")
    measure.add_argument("--root", required=True, type=Path, help="dataset root folder")
    measure.add_argument("--part", default="train", help="the part to measure (default: train)")
    measure.add_argument(
        "--image", type=_image_size, default=None, metavar="ROWSxCOLUMNS",
        help="means and spreads over the points a range image of this size shows (the nearest"
        " of each occupied pixel, over the split's range_image field of view), as CENet's"
        " normalisation sees them, e.g. 64x2048; default: over every point",
    )  # fmt: skip
    measure.add_argument("--json", action="store_true", help="print JSON")
    measure.set_defaults(func=_splits_measure)
