"""Tables in the layout of the paper's Tables 1–4 (§4), as Markdown from ``analysis.Table``.

A Markdown cell is ``mean ± spread (relative change vs UA)``, e.g. ``1.109 ± 0.004 (-2.54%)`` or ``9.7% ±
0.3 (-23.67%)``: set size with 3 decimals, rates in percent with 1 decimal (their spread in percentage
points), relative change with 2 decimals computed from the unrounded means, as the paper prints it. The value
is bold where it improves on UA (lower set size/help rate, higher coverage/verification rate).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

from cofine.conformal.bootstrap import DifferenceCI
from cofine.experiments.analysis import Row, Stats, Table

Column = tuple[str, str, str, int]  # key, header, kind (size | pct), better direction (-1 lower, +1 higher)
COLUMNS: tuple[Column, ...] = (
    ("set_size", "Set Size ↓", "size", -1),
    ("help_rate", "Help Rate ↓", "pct", -1),
    ("coverage", "Coverage", "pct", +1),
    ("verification_rate", "Verification Rate ↑", "pct", +1),
)
EXTRA_COLUMNS: tuple[Column, ...] = (
    ("top1_step_accuracy", "Top-1 step acc. ↑", "pct", +1),
    ("autonomous_success_rate", "Autonomous success ↑", "pct", +1),
    ("empty_step_rate", "Empty sets ↓", "pct", -1),
)
@dataclass(frozen=True)
class Domain:
    """How captions name an experiment's splits: the in-distribution one (``val``) and the OOD one."""

    val: str  # the in-distribution scenarios (short, in figure titles)
    ood: str  # the OOD scenarios (short)
    ood_long: str  # the OOD scenarios in Table 4's caption


DOMAINS = {
    "babyai": Domain("D", "D′", "D′, minicity"),
    "textworld": Domain("in-distribution games", "larger games", "larger TextWorld games of the same challenges"),
}


def domain_of(distribution: str | None) -> Domain:
    """The caption names of an experiment's ``data.distribution`` (BabyAI's where it is not recorded)."""
    return DOMAINS[distribution or "babyai"]


TITLES = {"table1": "Table 1", "table2": "Table 2", "table3": "Table 3", "table4": "Table 4"}
CAPTIONS = {
    "table1": "Comparative evaluations using 1−α = {cov} during both fine-tuning and validation.",
    "table2": "Evaluation of fine-tuned models on unseen test-time coverage thresholds 1−α (trained at {cov}).",
    "table3": "Evaluation under various values of λ with 1−α = {cov} during fine-tuning and validation.",
    "table4": "Evaluation in OOD scenarios ({ood_long}) using 1−α = {cov} during fine-tuning and validation; "
    "δ calibrated on {val}.",
}
FULL_SETS_MARK = "†"
FULL_SETS_NOTE = (
    f"{FULL_SETS_MARK} k = ⌈(D+1)(1−α)⌉ exceeds the D calibration scenarios: Algorithm 1 gives q̂ = +∞, every "
    "set is the full action set by construction (not a property of the model); calibrate on more scenarios"
)


def fmt_value(x: float | None, kind: str) -> str:
    if x is None:
        return "-"
    return f"{100.0 * x:.1f}%" if kind == "pct" else f"{x:.3f}"


def fmt_spread(stat: Stats, kind: str) -> str:
    """`` ± s`` (std; percentage points for rates) or `` [lo–hi]`` (minmax); empty for a single seed."""
    if stat.n <= 1:
        return ""
    scale, nd = (100.0, 1) if kind == "pct" else (1.0, 3)
    if stat.spread == "minmax":
        return f" [{scale * stat.min:.{nd}f}–{scale * stat.max:.{nd}f}]"
    return f" ± {scale * stat.std:.{nd}f}"


def fmt_rel(rel: float | None) -> str:
    """Relative change in percent as the paper prints it: ``(-2.54%)``, ``(+21.05%)``, ``(+0%)``."""
    if rel is None:
        return " (n/a)"
    if rel == 0:
        return " (+0%)"
    return f" ({rel:+.2f}%)"


def fmt_cell(stat: Stats, kind: str, rel: float | None, better: int, show_rel: bool) -> str:
    val = fmt_value(stat.mean, kind)
    if show_rel and rel is not None and rel * better > 0:
        val = f"**{val}**"
    return val + fmt_spread(stat, kind) + (fmt_rel(rel) if show_rel else "")


def markdown(headers: Sequence[str], body: Sequence[Sequence[str]], left: int = 1) -> str:
    """A Markdown table; the first ``left`` columns are left-aligned, the others right-aligned."""
    lines = ["| " + " | ".join(headers) + " |"]
    lines.append("|" + "|".join(":--" if i < left else "--:" for i in range(len(headers))) + "|")
    lines += ["| " + " | ".join(r) + " |" for r in body]
    return "\n".join(lines)


def row_cells(row: Row, columns: Sequence[Column] = COLUMNS) -> list[str]:
    rel = row.rel
    return [fmt_cell(row.stats[k], kind, None if rel is None else rel.get(k), better, rel is not None)
            for k, _, kind, better in columns]


def _label(row: Row, n_max: int = 1) -> str:
    """The row's label, with its seed count when fewer than the table's most, and † for full sets."""
    n = row.n_seeds
    seeds = f" ({n} seed{'s' if n > 1 else ''})" if n < n_max else ""
    return row.label + seeds + (f" {FULL_SETS_MARK}" if row.full_sets else "")


def method_table(rows: Sequence[Row], columns: Sequence[Column] = COLUMNS) -> str:
    """Method | Set Size ↓ | Help Rate ↓ | Coverage | Verification Rate ↑ (Tables 1, 3, 4)."""
    n_max = max((r.n_seeds for r in rows if r.group.method != "pretrained"), default=1)  # one pre-trained model
    body = [[_label(r, n_max if r.group.method != "pretrained" else 1), *row_cells(r, columns)] for r in rows]
    return markdown(["Method", *(c[1] for c in columns)], body)


def level_table(blocks: Sequence[tuple[float, Sequence[Row]]], columns: Sequence[Column] = COLUMNS) -> str:
    """1−α | Method | ... with one block of rows per coverage level (Table 2)."""
    body = []
    n_max = max((r.n_seeds for _, rows in blocks for r in rows), default=1)
    for cov, rows in blocks:
        for i, r in enumerate(rows):
            body.append([f"{100 * cov:g}%" if i == 0 else "", _label(r, n_max), *row_cells(r, columns)])
    return markdown(["1−α", "Method", *(c[1] for c in columns)], body, left=2)


def spread_note(rows: Sequence[Row]) -> str:
    """How to read the cells: number of seeds, which spread, what the parentheses and bold mean."""
    n = max((r.n_seeds for r in rows), default=1)
    sp = rows[0].stats["set_size"].spread if rows else "std"
    what = "± sample std (ddof=1)" if sp == "std" else "[min–max]"
    seeds = (
        f"Mean over {n} seeds, {what} across seeds (rates: percentage points)"
        + ("; rows without a spread have one seed" if min(r.n_seeds for r in rows) == 1 else "")
        if n > 1
        else "One seed per method (no spread)"
    )
    return f"{seeds}; in parentheses the relative change against UA, (x − UA) / UA; bold = better than UA"


def render_table(name: str, table: Table, cov: float, n_val: int | None = None,
                 domain: Domain = DOMAINS["babyai"]) -> str:
    """One of the four tables as Markdown with its caption (paper wording; ``domain`` names the splits)
    and the spread note."""
    rows = table.all_rows()
    body = level_table(table.blocks) if table.blocks else method_table(table.rows)
    where = f" {n_val} scenarios." if n_val else ""
    full = f" {FULL_SETS_NOTE}." if any(r.full_sets for r in rows) else ""
    found = [table.differences] if table.differences else []
    diffs = "".join(f"\n{differences_line(d)}\n" for d in [*found, *table.comparisons])
    caption = CAPTIONS[name].format(cov=f"{cov:g}", val=domain.val, ood_long=domain.ood_long)
    return f"**{TITLES[name]}.** {caption}{where}\n\n{body}\n\n_{spread_note(rows)}.{full}_\n{diffs}"


DIFF_LABELS = (("set_size", "set size", 1.0, ""), ("help_rate", "help rate", 100.0, " pts"),
               ("verification_rate", "verification rate", 100.0, " pts"), ("coverage", "coverage", 100.0, " pts"))


def differences_line(d: dict) -> str:
    """'CoFine − UA (paired 95 % bootstrap CI ...): set size −0.031 [−0.052, −0.010], ...' for Table 1."""
    parts = []
    for key, label, scale, unit in DIFF_LABELS:
        c = d["ci"].get(key)
        if c is None:
            continue
        sign = " (excludes 0)" if DifferenceCI(**c).excludes_zero() else ""
        parts.append(f"{label} {c['diff'] * scale:+.3f}{unit} [{c['lo'] * scale:+.3f}, {c['hi'] * scale:+.3f}]{sign}")
    level = next(iter(d["ci"].values()))
    return (
        f"_{d['b']} − {d['a']}, paired {level['level']:.0%} bootstrap interval over {d['seeds']} seed pair(s), "
        f"calibration and validation scenarios ({level['n_boot']} replicates): {'; '.join(parts)}._"
    )
