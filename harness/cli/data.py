"""`harness data make-toy | inspect`: simulate the toy dataset, summarise one scan."""

from __future__ import annotations

from pathlib import Path

from harness import plugins
from harness.cli.common import add, count, degrees, split_name
from harness.errors import HarnessError


def _make_toy(args) -> int:
    from harness.atomic import replaced_folder
    from harness.cli.common import writable_out
    from harness.data.splits import load_split
    from harness.data.toy import make_toy, toy_config

    split = load_split(args.split)
    if split.toy is None:
        raise HarnessError(f"split {split.name} has no 'toy' section: it is not a simulated split")
    config = toy_config(
        split.toy, seed=args.seed, beams=args.beams, azimuth_steps=args.azimuth_steps,
        fov_up=args.fov_up, fov_down=args.fov_down,
    )  # fmt: skip
    writable_out(args.out)  # as every command that writes a folder: checked, written whole
    with replaced_folder(args.out) as staging:
        make_toy(staging, config, progress=not args.quiet)
    scans = sum(s.scans for s in config.sequences)
    print(f"wrote {scans} toy scans (seed {config.seed}) in SemanticKITTI format to {args.out}")
    return 0


def _inspect(args) -> int:
    from harness.data.inventory import describe_scan
    from harness.data.readers import reader_for

    if not str(args.frame).isdigit():
        raise HarnessError(f"--frame {args.frame}: expected a frame number, e.g. 0 or 000123")
    reader = reader_for(args.dataset)
    scan = reader.read(args.root, args.sequence, args.frame, args.laser_root)
    info = describe_scan(scan, reader.label_map().class_names)
    if args.json:
        from harness import jsontext

        print(jsontext.dumps(info, indent=2))
        return 0
    print(f"{info['source']}: {info['points']} points")
    for axis, bounds in info["bounds"].items():
        if bounds:
            print(f"  {axis}: {bounds[0]:.2f} .. {bounds[1]:.2f} m")
    if "class_points" in info:
        print(f"  ignored points: {info['ignored_points']}")
        for name, n in info["class_points"].items():
            print(f"  {name:<16} {n}")
    else:
        print("  no labels")
    return 0


def add_data(commands) -> None:
    data = commands.add_parser("data", help="make the toy dataset, inspect a scan")
    data_cmd = data.add_subparsers(dest="data_command", required=True, metavar="ACTION")
    toy = data_cmd.add_parser(
        "make-toy",
        help="simulate a spinning LiDAR in procedural streets and write SemanticKITTI-format files",
        description="Ray-cast a simulated spinning LiDAR into generated street scenes and write the "
        "scans with raw semantic and instance ids in SemanticKITTI format. The same seed "
        "gives byte-identical files. Sequences and scan counts come from the split's 'toy' section.",
    )
    toy.add_argument(
        "--out", required=True, type=Path, help="output root (sequences/ is created in it)"
    )
    toy.add_argument(
        "--seed", type=count(0), default=None, help="generator seed (default: the split's, 0)"
    )
    toy.add_argument(
        "--split",
        type=split_name,
        default="toy",
        help="simulated split whose sequences to write (default: toy)",
    )
    # Bounded by memory: the ray casting holds about 4.4 KB a ray, so a scan of 256 x 4096
    # rays (twice the densest real sensor's 128 x 2048) took 4.5 GB; a billion beams asked
    # numpy for terabytes.
    toy.add_argument(
        "--beams", type=count(1, 256), default=None, help="laser beams, 1 to 256 (default 32)"
    )
    toy.add_argument(
        "--azimuth-steps", type=count(1, 4096), default=None,
        help="firings per revolution, 1 to 4096 (default 512)",
    )  # fmt: skip
    toy.add_argument(
        "--fov-up",
        type=degrees,
        default=None,
        help="upper field-of-view limit, degrees (default 2.0)",
    )
    toy.add_argument(
        "--fov-down",
        type=degrees,
        default=None,
        help="lower field-of-view limit, degrees (default -24.8)",
    )
    add(toy, "quiet")
    toy.set_defaults(func=_make_toy)
    inspect = data_cmd.add_parser(
        "inspect",
        help="points, per-class counts, ignored points and bounds of one scan",
        description="Read one scan exactly as training does (for PandaSet: Pandar64 points only, in "
        "the ego frame) and summarise it.",
    )
    inspect.add_argument("--dataset", required=True, choices=plugins.names(plugins.DATASETS))
    inspect.add_argument("--root", required=True, type=Path, help="dataset root folder")
    inspect.add_argument("--sequence", required=True, help="sequence folder name, e.g. 08 or 002")
    inspect.add_argument("--frame", required=True, help="frame number, e.g. 0 or 000123")
    inspect.add_argument(
        "--laser-root", type=Path, default=None, help="PandaSet only: folder with laser ids"
    )
    inspect.add_argument("--json", action="store_true", help="print JSON")
    inspect.set_defaults(func=_inspect)
