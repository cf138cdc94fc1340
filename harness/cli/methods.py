"""`harness methods list | show`: the installed methods and a resolved configuration."""

from __future__ import annotations

import contextlib
import json
import sys

from harness.cli.common import add, split_name
from harness.errors import HarnessError


def _methods_list(args) -> int:
    from harness.train.method import get_method, known_methods
    from harness.train.recipe import load_recipe

    broken = []
    for name in known_methods():
        try:  # a broken plug-in or recipe: list the others, then name it
            method = get_method(name)
        except HarnessError as exc:
            broken.append(str(exc))
            continue
        try:  # a recipe that does not load would fail the method's first run
            if method.recipe:
                load_recipe(method.recipe, options=method.options)
        except HarnessError as exc:
            broken.append(f"method {name!r}: {exc}")
            continue
        print(f"{name:<18} {method.summary}")
    for exc in broken:
        print(f"harness: error: {exc}", file=sys.stderr)
    return 2 if broken else 0


# `methods show` without --split: every method's recipe is written for SemanticKITTI's
# standard split first (the authors' own setup); the others adapt it.
DEFAULT_SPLIT = "kitti_standard"
DEFAULT_WHY = "SemanticKITTI's standard split, the setup the authors' recipes are written for"


def option_lines(options: type | None) -> list[str]:
    """One line per option of a method: key, type, default and the range it accepts."""
    import dataclasses
    import typing

    from harness.config import option_ranges

    if options is None:
        return ["  no options"]
    ranges, hints = option_ranges(options), typing.get_type_hints(options)
    lines = []
    for item in dataclasses.fields(options):
        factory = item.default_factory
        default = item.default if factory is dataclasses.MISSING else factory()
        hint = hints[item.name]
        kind = hint.__name__ if isinstance(hint, type) else str(hint)
        each = "each entry " if typing.get_origin(hint) in (list, dict) else ""
        accepts = f", {each}{ranges[item.name].describe()}" if item.name in ranges else ""
        lines.append(f"  options.{item.name}: {kind} = {default!r}{accepts}")
    return lines


def reads_line(reads: tuple[str, ...]) -> str:
    """Which of the shared settings (harness/config.py METHOD_SETTINGS) a method reads."""
    from harness.config import METHOD_SETTINGS

    if set(METHOD_SETTINGS) <= set(reads):
        return "reads every shared model, data, augment and loss setting"
    unread = len(METHOD_SETTINGS) - len(reads)
    shown = ", ".join(key for key in METHOD_SETTINGS if key in reads) or "none"
    return f"reads {shown} of the shared settings (--set of the {unread} others is refused)"


def _methods_show(args) -> int:
    from harness.data.splits import load_split
    from harness.train.method import get_method, resolve_config
    from harness.train.recipe import load_recipe

    if args.options:  # no model: the options dataclass alone (a named split still checked)
        other = next(
            (f for f, on in (("--json", args.json), ("--estimate", args.estimate)) if on), None
        )
        if other is not None:  # each was dropped silently
            raise HarnessError(f"--options lists the options alone, with no model for {other}")
        method = get_method(args.name)
        if args.split is not None:
            load_split(args.split)
        print(f"{method.name}'s options (--set options.KEY=VALUE), default and range:")
        print("\n".join(option_lines(method.options)))
        return 0
    method, split = get_method(args.name), load_split(args.split or DEFAULT_SPLIT)
    if args.split is None and not args.json:
        print(f"(no --split: the default setup, {DEFAULT_SPLIT}: {DEFAULT_WHY})")
    config = resolve_config(method, split, args.set)
    # The files the defaults came from, base first (none: the method's own default_config).
    recipe = (
        [f.source for f in load_recipe(method.recipe, options=method.options)]
        if method.recipe
        else []
    )
    parameters = cost = None
    # an authors' builder may print (Cylinder3D's prints its grid): not into --json's output
    with contextlib.redirect_stdout(sys.stderr):
        if not method.runs_itself:  # counted on the meta device: nothing allocated
            import torch

            from harness.train.method import check_model_size

            parameters = check_model_size(method, config, split, torch.device("cpu"))
        if args.estimate:
            from harness.run.estimate import estimate

            cost = estimate(method, config, split)
    if args.json:
        print(
            json.dumps(
                {
                    "config": config.to_dict(),
                    "config_hash": config.digest(),
                    "parameters": parameters,
                    "setup": split.setup,
                    "recipe": recipe,
                    "reads": list(method.reads),
                    **({"estimate": cost.to_dict()} if cost else {}),
                },
                indent=2,
            )
        )
        return 0
    counted = "no model in the harness" if parameters is None else f"{parameters:,} parameters"
    print(f"{method.name} on {split.name}: {counted}, config {config.digest()}")
    print(f"  setup {split.setup}, recipe {' + '.join(recipe) or 'in code'}")
    print(f"  {reads_line(method.reads)}")
    official = method.provenance().get("official_parameters")
    if official is not None:
        print(f"  the authors' model at their SemanticKITTI configuration: {official:,} parameters")
    for section, values in config.to_dict().items():
        if isinstance(values, dict):
            print(f"  {section}:")
            for key, value in values.items():
                print(f"    {key}: {value}")
    for line in cost.lines() if cost else []:
        print(line)
    return 0


def add_methods(commands) -> None:
    methods = commands.add_parser("methods", help="list the methods, show a resolved configuration")
    methods_cmd = methods.add_subparsers(dest="methods_command", required=True, metavar="ACTION")
    methods_cmd.add_parser("list", help="the registered methods").set_defaults(func=_methods_list)
    mshow = methods_cmd.add_parser(
        "show",
        help="the resolved configuration of a method on a split, its parameter count and the "
        "shared settings it reads (Method.reads)",
    )
    mshow.add_argument("name", help="method name (see `harness methods list`)")
    mshow.add_argument(
        "--split", type=split_name, default=None,
        help=f"split name or split YAML file (default {DEFAULT_SPLIT}: {DEFAULT_WHY}; said so)",
    )  # fmt: skip
    add(mshow, "set")
    mshow.add_argument(
        "--json", action="store_true", help="print JSON (parameter count under 'parameters')"
    )
    mshow.add_argument(
        "--estimate", action="store_true",
        help="also estimate, from the model built on the meta device (nothing allocated), its "
        "parameters and model state (16 bytes a parameter under AdamW, 12 under SGD with momentum); for a model whose input is shapes "
        "alone (the WaffleIron family) a training step's FLOPs, activation memory and which "
        "GPU it fits; the other families' kernel maps need values, and it says so",
    )  # fmt: skip
    mshow.add_argument(
        "--options", action="store_true",
        help="list the method's options instead: type, default and the range each accepts",
    )  # fmt: skip
    mshow.set_defaults(func=_methods_show)
