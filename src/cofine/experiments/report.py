"""REPORT.md of an experiment: the four tables of §4, the figures, per-family and extra metrics appendices."""

from __future__ import annotations

from pathlib import Path

from cofine.experiments.analysis import TABLE_METRICS, full_set_levels, level_key
from cofine.experiments.paper_reference import PAPER_NOTE, PAPER_TABLE1
from cofine.experiments.plots import label_of
from cofine.experiments.tables import COLUMNS, EXTRA_COLUMNS, _md, fmt_cell, render_table
from cofine.experiments.verdict import render_comparison
from cofine.io import atomic_write_text

FIGURES = (
    (
        "alpha_curves.png",
        "Help rate, set size and coverage against 1−α (fine grid, same scores; band = min–max over seeds)",
    ),
    ("training_curves.png", "Training curves: loss terms and δ per epoch of every fine-tuning run"),
    ("help_rate_per_family.png", "Help rate per mission family (validation, D)"),
    ("help_rate_per_family_ood.png", "Help rate per mission family (OOD, D′)"),
    ("set_size_hist.png", "Histogram of prediction-set sizes (validation, D)"),
)


def _full_sets_note(agg: dict) -> str:
    """' From 1−α = x % on (hatched), k > D: ...' when the α-grid reaches past the calibration set's size."""
    full = full_set_levels(agg)
    if not full:
        return ""
    return (
        f" From 1−α = {100 * min(full):g} % on (hatched), k = ⌈(D+1)(1−α)⌉ exceeds the D calibration "
        "scenarios, so Algorithm 1 gives q̂ = +∞ and every set is the full action set."
    )


def _family_table(agg: dict, groups: list[str], lk: str, split: str) -> str:
    body = []
    for g in groups:
        cell = agg.get(g, {}).get("levels", {}).get(lk, {}).get(split)
        if not cell:
            continue
        for fam, st in cell["per_family"].items():
            n = int(st["n_scenarios"]["mean"])
            body.append(
                [
                    fam,
                    label_of(g),
                    str(n),
                    *(fmt_cell(st[k], kind, None, b, False) for k, _, kind, b in COLUMNS),
                ]
            )
    body.sort(key=lambda r: r[0])
    return _md(["Family", "Method", "n", *(c[1] for c in COLUMNS)], body, left=2)


def _extra_table(agg: dict, lk: str, split: str) -> str:
    body = []
    for g, a in agg.items():
        cell = a["levels"].get(lk, {}).get(split)
        if not cell:
            continue
        delta = a["levels"][lk]["delta"]
        body.append(
            [
                label_of(g),
                f"{delta['mean']:.4f}",
                *(fmt_cell(cell[k], kind, None, b, False) for k, _, kind, b in EXTRA_COLUMNS),
            ]
        )
    return _md(["Method", "δ", *(c[1] for c in EXTRA_COLUMNS)], body)


def render_report(results: dict, figures: dict[str, Path]) -> str:
    """The whole REPORT.md text from ``results`` (see pipeline.build_results) and the written figures."""
    cfg, info = results["config"], results["run"]
    cov = cfg["eval"]["coverage"]
    lk = level_key(cov)
    d = cfg["data"]
    lines = [
        f"# cofine experiment `{cfg['name']}`",
        "",
        f"- command: `{info['command']}`",
        f"- date: {info['date']}; machine: {info['machine']}",
        f"- model: `{info['model_identity']}` (config `model: {cfg['model']}`)"
        + (f" — {info['model_note']}" if info.get("model_note") else ""),
        f"- data: D (babyai) train {d['n_train']} / cal {d['n_cal']} / val {d['n_val']} scenarios, "
        f"D′ (minicity) val {d['n_ood']}; prompt style `{cfg['style']}`; data seed {d['seed']}",
        f"- seeds: {cfg['methods']['seeds']}; λ (Ours) = {cfg['methods']['main_lambda']:g}; sub-runs: "
        f"{info['n_subruns']} ({info['n_reused']} reused); sweep time {info['elapsed_s'] / 60:.1f} min this invocation, "
        f"{wall_clock(info)[0] / 60:.1f} min over the invocations that ran sub-runs",
        "- all numbers are in `results.json`; every model is calibrated on M_cal (Algorithm 1) at each 1−α and "
        "evaluated offline on the expert trajectories of the validation scenarios (§4.1 metrics).",
        "",
    ]
    t = results["tables"]
    lines.append(render_table("table1", t["table1"], cov, d["n_val"]))
    lines += [
        "For comparison, the paper's Table 1 (published numbers, not computed here):",
        "",
        PAPER_TABLE1,
        "",
        f"_{PAPER_NOTE}_",
        "",
    ]
    lines.append(render_table("table2", t["table2"], cov, d["n_val"]))
    lines.append(render_table("table3", t["table3"], cov, d["n_val"]))
    if "table4" in t:
        lines.append(render_table("table4", t["table4"], cov, d["n_ood"]))
    lines += ["## Against the paper", "", render_comparison(results), "## Figures", ""]
    agg = results["groups"]
    for fname, caption in FIGURES:
        if fname in figures:
            lines += [f"**{caption}.**{_full_sets_note(agg) if fname == 'alpha_curves.png' else ''}", ""]
            lines += [f"![{caption}]({fname})", ""]
    t1_groups = [r["group"] for r in t["table1"]["rows"]]
    lines += [
        "## Appendix A: per-family breakdown",
        "",
        f"Validation (D) at 1−α = {cov:g}, the models of Table 1:",
        "",
        _family_table(agg, t1_groups, lk, "val"),
        "",
    ]
    if "table4" in t:
        lines += [
            f"OOD (D′, minicity) at 1−α = {cov:g}, δ calibrated on D:",
            "",
            _family_table(agg, [r["group"] for r in t["table4"]["rows"]], lk, "ood"),
            "",
        ]
    lines += [
        "## Appendix B: further metrics",
        "",
        f"Validation (D) at 1−α = {cov:g}; δ = mean calibrated threshold; empty sets = steps with C(t) = ∅ "
        "(the robot halts; counted as a coverage miss); autonomous success = every set is the singleton {τ(t)}.",
        "",
        _extra_table(agg, lk, "val"),
        "",
        "## Appendix C: sub-runs",
        "",
        _md(
            ["Sub-run", "Time (s)", "This invocation"],
            [
                [k, f"{v['elapsed_s']:.1f}", "ran" if v["ran"] else "reused"]
                for k, v in info["subruns"].items()
            ],
        ),
        "",
        "Resolved config: `config.yaml`; library versions: `versions.json`.",
        "",
    ]
    return "\n".join(lines)


README_BEGIN = "<!-- results:begin -->"
README_END = "<!-- results:end -->"


def render_readme_results(results: dict, run_dir: str) -> str:
    """The README's results block: the run's Table 1 with its provenance, next to the paper's Table 1.

    Everything here comes from ``results`` (the run's results.json) so the README never holds typed-in
    numbers; ``scripts/readme_results.py`` writes it between ``README_BEGIN`` and ``README_END``.
    """
    cfg, info = results["config"], results["run"]
    d = cfg["data"]
    total_s = sum(v["elapsed_s"] for v in info["subruns"].values())
    wall_s, ran, last_date = wall_clock(info)
    rebuilt = f"; tables rebuilt from its scores on {info['date']}" if info["date"] != last_date else ""
    return "\n".join(
        [
            README_BEGIN,
            f"<!-- written by `python scripts/readme_results.py {run_dir}` from {run_dir}/results.json; "
            "do not edit by hand -->",
            "",
            f"- command: `{info['command']}`",
            f"- date: {last_date}{rebuilt}; machine: {info['machine']}",
            f"- model: `{info['model_identity']}`; prompt style `{cfg['style']}`; D train {d['n_train']} / cal "
            f"{d['n_cal']} / val {d['n_val']} scenarios, D′ {d['n_ood']}; seeds {cfg['methods']['seeds']}",
            f"- compute: {total_s / 60:.0f} min summed over {info['n_subruns']} sub-runs, "
            f"{cfg.get('runtime', {}).get('parallel', 1)} at a time; {wall_s / 60:.0f} min wall clock over the "
            f"{ran} invocation(s) that ran sub-runs; all four tables, plots and per-family numbers in "
            f"`{run_dir}/REPORT.md`",
            "",
            render_table("table1", results["tables"]["table1"], cfg["eval"]["coverage"], d["n_val"]),
            "The paper's Table 1 (published numbers, not computed here):",
            "",
            PAPER_TABLE1,
            "",
            f"_{PAPER_NOTE}_",
            "",
            render_comparison(results),
            README_END,
        ]
    )


def wall_clock(info: dict) -> tuple[float, int, str]:
    """(wall-clock seconds, count, date of the last) over the invocations that ran sub-runs; without a
    history (older results), this invocation's."""
    ran = [v for v in info.get("invocations", []) if v.get("n_ran")]
    if not ran:
        return float(info["elapsed_s"]), 1, str(info["date"])
    return float(sum(v["elapsed_s"] for v in ran)), len(ran), str(ran[-1]["date"])


def replace_readme_block(readme: str, block: str) -> str:
    """``readme`` with the text between the results markers (markers included) replaced by ``block``."""
    from cofine.errors import CofineError

    i, j = readme.find(README_BEGIN), readme.find(README_END)
    if i < 0 or j < i:
        raise CofineError(
            f"the README has no results block: add a line {README_BEGIN} and a later line {README_END} "
            "where the results should go"
        )
    return readme[:i] + block + readme[j + len(README_END) :]


def write_report(path: Path, results: dict, figures: dict[str, Path]) -> Path:
    atomic_write_text(path, render_report(results, figures))
    return path


__all__ = [
    "FIGURES",
    "README_BEGIN",
    "README_END",
    "TABLE_METRICS",
    "render_readme_results",
    "render_report",
    "replace_readme_block",
    "write_report",
]
