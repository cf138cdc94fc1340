"""`harness results --environment`: how the run sets' environments differ (the CPU, its
instruction set, the numerics mode, threads, library builds), one row per run set and
environment, only the entries that are not the same in every record."""

from __future__ import annotations

from typing import Any

# Entries that differ between any two runs without bearing on the numbers.
_IGNORED = ("git_commit", "allow_dirty", "dataset_root")


def flat(value: Any, prefix: str = "") -> dict[str, Any]:
    """A nested record section as one level of dotted keys."""
    if isinstance(value, dict):
        out: dict[str, Any] = {}
        for key, item in value.items():
            out.update(flat(item, f"{prefix}{key}."))
        return out
    return {prefix[:-1]: value}


# A record from before generic_kernels named its mode stored a bool: true was 1 or reference.
_LEGACY_KERNELS = {False: "off", True: "generic or reference (a record of true)"}


def flat_environment(environment: dict | None) -> dict[str, Any]:
    """A record's environment as dotted keys, an old record's entries in today's terms."""
    out = flat(environment or {})
    kernels = out.get("generic_kernels")
    if isinstance(kernels, bool):
        out["generic_kernels"] = _LEGACY_KERNELS[kernels]
    return out


def environment_rows(records: list[dict]) -> tuple[list[str], list[list[str]]]:
    """(the entries that differ, one row per run set and environment: run set, seeds, values)."""
    envs = [flat_environment(r.get("environment")) for r in records]
    keys = sorted({k for e in envs for k in e} - set(_IGNORED))
    differing = [k for k in keys if len({repr(e.get(k)) for e in envs}) > 1]
    rows: dict[tuple, list] = {}
    for record, env in zip(records, envs):
        digest = (record.get("run_set") or {}).get("digest", "-")
        run_set = f"{record['method']}/{record['split']}/{record.get('variant', '-')}-{digest}"
        values = tuple("-" if env.get(k) is None else str(env.get(k)) for k in differing)
        rows.setdefault((run_set, values), []).append(record["seed"])
    return differing, [[rs, str(len(seeds)), *vals] for (rs, vals), seeds in sorted(rows.items())]


def environment_lines(records: list[dict]) -> list[str]:
    keys, rows = environment_rows(records)
    if not keys:
        return [f"every one of the {len(records)} records ran in the same recorded environment"]
    header = ["run set", "runs", *keys]
    table = [header, *rows]
    widths = [max(len(row[i]) for row in table) for i in range(len(header))]
    return ["  ".join(c.ljust(w) for c, w in zip(row, widths)).rstrip() for row in table]
