"""What several command groups share: the common flags and argparse types."""

from __future__ import annotations

import argparse
from pathlib import Path

from harness.errors import HarnessError

SET_HELP = (
    "override one configuration value, e.g. optim.lr=0.001 or model.planes=xy,xz,yz; repeatable. "
    "Sections: model, data, optim, train, augment, eval, external (see `harness methods show`); "
    "each key once"
)


class SetOnce(argparse.Action):
    """--set's append that refuses a key given twice: with last-wins a script's second
    `optim.lr=` would silently replace its first, and the record would show only one."""

    def __call__(self, parser, namespace, value, option_string=None):
        given = getattr(namespace, self.dest) or []
        key = value.partition("=")[0].strip()
        earlier = [v for v in given if "=" in v and v.partition("=")[0].strip() == key]
        if "=" in value and earlier:
            raise argparse.ArgumentError(
                self, f"{key} given twice ({earlier[0]!r}, then {value!r}): give each key once"
            )
        setattr(namespace, self.dest, [*given, value])


def budget_text(text: str) -> str:
    """An argparse type for --budget: the text as given, refused here where a digit is not an
    ASCII one (`steps=²` passes str.isdigit and then fails int(): a traceback; `steps=５` would
    be read as 5). harness/budget.py checks the rest."""
    if not text.isascii():
        raise argparse.ArgumentTypeError(
            f"{text!r}: expected steps=N or steps=N,batch=B with ASCII digits"
        )
    return text


def split_name(text: str) -> str:
    """An argparse type for a split: a bundled name as given, or a split YAML file that reads
    as text (one in another encoding gave a UnicodeDecodeError traceback)."""
    path = Path(text)
    if path.suffix in (".yaml", ".yml") and path.is_file():
        try:
            path.read_bytes().decode("utf-8")
        except UnicodeDecodeError as exc:
            raise argparse.ArgumentTypeError(
                f"{text}: not UTF-8 text ({exc.reason} at byte {exc.start}); save it as UTF-8"
            ) from None
        except OSError as exc:
            raise argparse.ArgumentTypeError(f"{text}: cannot be read ({exc.strerror})") from None
    return text


def count(low: int, high: int | None = None):
    """An argparse type: a whole number of at least `low` and at most `high` (argparse
    names the flag)."""

    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected a whole number, got {text!r}") from None
        if value < low:
            raise argparse.ArgumentTypeError(f"must be at least {low}, got {value}")
        if high is not None and value > high:
            raise argparse.ArgumentTypeError(f"must be at most {high}, got {value}")
        return value

    return parse


def degrees(text: str) -> float:
    """An argparse type: an elevation angle, a finite number of degrees in [-90, 90]."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number of degrees, got {text!r}") from None
    if not -90.0 <= value <= 90.0:  # nan fails too
        raise argparse.ArgumentTypeError(f"must be between -90 and 90 degrees, got {text}")
    return value


def resolved(path: Path, flag: str) -> Path:
    """path.resolve(); a symbolic link that leads back to itself (Python's RuntimeError) is a
    one-line error naming `flag`."""
    try:
        return Path(path).resolve()
    except RuntimeError as exc:
        raise HarnessError(f"{flag} {path}: a symbolic link that leads back to itself") from exc


def writable_out(folder: Path, results: Path | None = None) -> Path:
    """--out, checked before any work by every command that writes a folder: writable,
    replaceable whole (harness/atomic.py), and neither inside nor holding the results folder
    (a command that reads one) or the cache, which replacing it would delete."""
    from harness.atomic import check_replaceable
    from harness.data.cache import default_cache_dir
    from harness.run.records import ensure_writable

    out = resolved(folder, "--out")
    kept_folders = [("the cache", default_cache_dir())]
    if results is not None:
        kept_folders.insert(0, ("--results", Path(results)))
    for name, kept in kept_folders:
        kept = kept.resolve()
        if out == kept or out.is_relative_to(kept) or kept.is_relative_to(out):
            raise HarnessError(
                f"--out {folder}: overlaps {name} ({kept}), which replacing the output folder "
                "would delete; give a folder apart from it"
            )
    check_replaceable(folder)
    ensure_writable(folder, "--out folder")
    return folder


def results_folder(results: Path) -> Path:
    """--results names a folder (absent: nothing run yet); a file there would read as empty."""
    if results.exists() and not results.is_dir():
        raise HarnessError(f"--results {results}: not a folder (the results folder holds runs/)")
    return results


COMMON_ARGUMENTS = {
    "method": (("--method",), {"required": True, "help": "method name (see `harness methods list`)"}),
    "split": (("--split",), {"required": True, "type": split_name, "help": "split name (see `harness splits list`) or split YAML file"}),
    "results": (("--results",), {"type": Path, "default": Path("results"), "help": "results folder (default: results)"}),
    "device": (("--device",), {"default": "cpu", "help": "cpu, cuda or cuda:N (default cpu)"}),
    "set": (("--set",), {"action": SetOnce, "default": [], "metavar": "KEY=VALUE", "help": SET_HELP}),
    "quiet": (("--quiet",), {"action": "store_true", "help": "no progress bars"}),
    "variant": (("--variant",), {"default": None, "metavar": "NAME", "help": "a named variant (harness/variants.yaml; `harness reproduce --list` shows them): its overrides first, then --set; the name is recorded"}),
    "budget": (("--budget",), {"type": budget_text, "default": None, "metavar": "steps=N[,batch=B]", "help": "train every method for N optimiser steps of B scans (default B: the method's own batch size), each keeping its input, loss, augmentations and schedule shape, its warm-up and validation rhythm scaled to the budget; recorded and part of the run set (docs/concepts.md, Budgets)"}),
    "tuning": (("--tuning",), {"type": Path, "default": None, "metavar": "FOLDER", "help": "a folder of `harness tune` files (RESULTS/tuning): train with the choice tuned for this method, split, variant and budget, and name the file in every record (refused where none was tuned)"}),
    "choose": (("--choose",), {"action": "append", "default": [], "metavar": "DIGEST", "help": "where several run sets fit one row, the one whose digest starts with DIGEST (repeatable; the error lists the candidates)"}),
}  # fmt: skip


def add(parser: argparse.ArgumentParser, *names: str) -> None:
    for name in names:
        flags, options = COMMON_ARGUMENTS[name]
        parser.add_argument(*flags, **options)
