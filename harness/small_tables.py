"""Tab. 5 (ablation), Tab. 6 (augmentation comparison) and Tab. 7 (inference time):
the harness's numbers next to the ones the paper reports.

A harness cell shows the best of N runs (the paper's convention) and, after it, the
mean ± std over seeds and N; "–" where no stored run matches the row.
"""

from __future__ import annotations

from harness.stats import summarise_values
from harness.tables import RERUN, template_environment

ABLATION_CAPTION = (
    "Ablation study on the proposed segmentation pipeline, SemanticKITTI validation set, small data "
    "setup: runs of this harness (best of N; mean $\\pm$ std) next to the mIoU the paper reports."
)
AUGMENTATION_CAPTION = (
    "Geometry-aware Instance CutMix, SemanticKITTI validation set, small data setup: runs of this "
    "harness (best of N) next to the values the paper reports (in parentheses)."
)
INFERENCE_CAPTION = (
    "Inference time per scan (ms, median over scans after warm-up; preprocessing timed apart) "
    "measured by harness bench, next to the paper's figures on one NVIDIA A40."
)


def ablation_switches(config: dict) -> tuple[bool, bool, bool, bool, bool]:
    """(swish gate, layer skip, polar grid, Instance CutMix, geometry aware) of a run's config."""
    model, augment = config["model"], config["augment"]
    return (
        bool(model["gate"]), bool(model["layer_skip"]), "polar" in model["planes"],
        bool(augment["instance_cutmix"]), bool(augment["instance_cutmix"] and augment["geometry_aware"]),
    )  # fmt: skip


def cell(runs: list[dict]) -> str:
    if not runs:
        return "--"
    s = summarise_values([r["miou_all"] for r in runs])
    spread = f" ({s.mean:.1f}$\\pm${s.std:.1f}, n={s.n})" if s.n > 1 else " (n=1)"
    return f"{s.best:.1f}{spread}"


def ablation_rows(reported: dict, records: list[dict]) -> tuple[list[str], list[list[str]]]:
    spec = reported["ablation-study"]
    runs = [
        r
        for r in records
        if r["method"] == "3pnet"
        and r["split"] == spec["split"]
        and r.get("eval_part", "val") == "val"
    ]
    header = [
        "Swish-Gated",
        "Layer Skip",
        "Polar Grid",
        "Instance CutMix",
        "Geom. Aware",
        "mIoU (harness)",
        "mIoU (paper)",
    ]
    rows = []
    for row in spec["rows"]:
        wanted = tuple(row["switches"])
        matching = [r for r in runs if ablation_switches(r["config"]) == wanted]
        rows.append(
            ["\\cmark" if on else "" for on in wanted] + [cell(matching), f"{row['miou']:.1f}"]
        )
    return header, rows


def augmentation_variant(config: dict) -> str:
    augment = config["augment"]
    if not augment["instance_cutmix"]:
        return "baseline"
    return "geometry_aware" if augment["geometry_aware"] else "cutmix"


def full_point_cloud(config: dict) -> bool:
    limit = config["data"]["max_points"]
    return limit is None or limit >= 200_000


# Reported row name -> harness method, from the per-class tables' map (CutMix rows left out).
HARNESS_NAMES = {name: method for name, (method, cutmix) in RERUN.items() if not cutmix}


def augmentation_rows(reported: dict, records: list[dict]) -> tuple[list[str], list[list[str]]]:
    spec = reported["augmentation_comparison"]
    header = ["Method", "Full PC", "Baseline", "CutMix", "Geom. Aware"]
    rows = []
    for row in spec["rows"]:
        method = HARNESS_NAMES.get(row["method"])
        runs = [
            r for r in records
            if method and r["method"] == method and r["split"] == spec["split"]
            and full_point_cloud(r["config"]) == row["full_pc"]
        ]  # fmt: skip
        cells = []
        for variant in ("baseline", "cutmix", "geometry_aware"):
            matching = [r for r in runs if augmentation_variant(r["config"]) == variant]
            best = f"{max(r['miou_all'] for r in matching):.1f}" if matching else "--"
            cells.append(f"{best} ({row[variant]:.1f})")
        rows.append([row["method"], "\\cmark" if row["full_pc"] else "\\xmark"] + cells)
    return header, rows


def inference_rows(reported: dict, bench_records: list[dict]) -> tuple[list[str], list[list[str]]]:
    spec = reported["inference-time"]
    header = ["Method", "ms per scan (harness)", "device", f"ms per scan (paper, {spec['device']})"]
    rows = []
    for row in spec["rows"]:
        method = HARNESS_NAMES.get(row["method"])  # the merged-layer WaffleIron has no harness twin
        mine = [b for b in bench_records if method and b["method"] == method]
        measured = f"{min(b['model_ms_median'] for b in mine):.1f}" if mine else "--"
        device = (
            mine[0]["environment"].get("cuda_device", mine[0]["environment"]["device"])
            if mine
            else "--"
        )
        rows.append([row["method"], measured, device, str(row["ms"])])
    return header, rows


def render(label: str, caption: str, header: list[str], rows: list[list[str]]) -> str:
    template = template_environment().get_template("summary.tex.j2")
    return template.render(label=label, caption=caption, header=header, rows=rows)


def render_markdown(header: list[str], rows: list[list[str]]) -> str:
    def plain(text: str) -> str:
        return (
            text.replace("$^{\\dag}$", "†")
            .replace("\\cmark", "✓")
            .replace("\\xmark", "✗")
            .replace("$\\pm$", " ± ")
            .replace("--", "–")
        )

    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(plain(c) for c in row) + " |" for row in rows]
    return "\n".join(lines) + "\n"
