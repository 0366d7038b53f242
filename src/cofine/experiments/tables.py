"""Markdown tables in the layout of the paper's Tables 1–4 (§4), from the row dicts of ``analysis``.

A cell is ``mean ± spread (relative change vs UA)``, e.g. ``1.109 ± 0.004 (-2.54%)`` or ``9.7% ± 0.3
(-23.67%)``: set size with 3 decimals, rates in percent with 1 decimal (their spread in percentage points),
relative change with 2 decimals computed from the unrounded means, as the paper prints it. The value is
bold where it improves on UA (lower set size/help rate, higher coverage/verification rate).
"""

from __future__ import annotations

from collections.abc import Sequence

COLUMNS: tuple[tuple[str, str, str, int], ...] = (
    # key, header, kind, better direction (-1 lower is better, +1 higher is better)
    ("set_size", "Set Size ↓", "size", -1),
    ("help_rate", "Help Rate ↓", "pct", -1),
    ("coverage", "Coverage", "pct", +1),
    ("verification_rate", "Verification Rate ↑", "pct", +1),
)
EXTRA_COLUMNS: tuple[tuple[str, str, str, int], ...] = (
    ("top1_step_accuracy", "Top-1 step acc. ↑", "pct", +1),
    ("autonomous_success_rate", "Autonomous success ↑", "pct", +1),
    ("empty_step_rate", "Empty sets ↓", "pct", -1),
)


def fmt_value(x: float, kind: str) -> str:
    return f"{100.0 * x:.1f}%" if kind == "pct" else f"{x:.3f}"


def fmt_spread(st: dict, kind: str) -> str:
    """`` ± s`` (std; percentage points for rates) or `` [lo–hi]`` (minmax); empty for a single seed."""
    if st.get("n", 1) <= 1:
        return ""
    scale, nd = (100.0, 1) if kind == "pct" else (1.0, 3)
    if st.get("spread", "std") == "minmax":
        return f" [{scale * st['min']:.{nd}f}–{scale * st['max']:.{nd}f}]"
    return f" ± {scale * st['std']:.{nd}f}"


def fmt_rel(rel: float | None) -> str:
    """Relative change in percent as the paper prints it: ``(-2.54%)``, ``(+21.05%)``, ``(+0%)``."""
    if rel is None:
        return " (n/a)"
    if rel == 0:
        return " (+0%)"
    return f" ({rel:+.2f}%)"


def fmt_cell(st: dict, kind: str, rel: float | None, better: int, show_rel: bool) -> str:
    val = fmt_value(st["mean"], kind)
    if show_rel and rel is not None and rel * better > 0:
        val = f"**{val}**"
    return val + fmt_spread(st, kind) + (fmt_rel(rel) if show_rel else "")


def _md(headers: Sequence[str], body: Sequence[Sequence[str]], left: int = 1) -> str:
    lines = ["| " + " | ".join(headers) + " |"]
    lines.append("|" + "|".join(":--" if i < left else "--:" for i in range(len(headers))) + "|")
    lines += ["| " + " | ".join(r) + " |" for r in body]
    return "\n".join(lines)


def row_cells(row: dict, columns: Sequence[tuple[str, str, str, int]] = COLUMNS) -> list[str]:
    rel = row.get("rel")
    return [
        fmt_cell(row["stats"][k], kind, None if rel is None else rel.get(k), better, rel is not None)
        for k, _, kind, better in columns
    ]


FULL_SETS_MARK = "†"
FULL_SETS_NOTE = (
    f"{FULL_SETS_MARK} k = ⌈(D+1)(1−α)⌉ exceeds the D calibration scenarios: Algorithm 1 gives q̂ = +∞, every "
    "set is the full action set by construction (not a property of the model); calibrate on more scenarios"
)


def _label(row: dict, n_max: int = 1) -> str:
    """The row's label, with its seed count when fewer than the table's most, and † for full sets."""
    n = row.get("n_seeds", 1)
    seeds = f" ({n} seed{'s' if n > 1 else ''})" if n < n_max else ""
    return row["label"] + seeds + (f" {FULL_SETS_MARK}" if row.get("full_sets") else "")


def _n_max(rows: Sequence[dict]) -> int:
    return max((r.get("n_seeds", 1) for r in rows), default=1)


def method_table(rows: Sequence[dict], columns: Sequence[tuple[str, str, str, int]] = COLUMNS) -> str:
    """Method | Set Size ↓ | Help Rate ↓ | Coverage | Verification Rate ↑ (Tables 1, 3, 4)."""
    n_max = _n_max([r for r in rows if r["group"] != "pretrained"])  # one pre-trained model: no seeds
    body = [[_label(r, n_max if r["group"] != "pretrained" else 1), *row_cells(r, columns)] for r in rows]
    return _md(["Method", *(c[1] for c in columns)], body)


def level_table(blocks: Sequence[dict], columns: Sequence[tuple[str, str, str, int]] = COLUMNS) -> str:
    """1−α | Method | ... with one block of rows per coverage level (Table 2)."""
    body = []
    n_max = _n_max([r for b in blocks for r in b["rows"]])
    for b in blocks:
        for i, r in enumerate(b["rows"]):
            lvl = f"{100 * b['coverage_target']:g}%" if i == 0 else ""
            body.append([lvl, _label(r, n_max), *row_cells(r, columns)])
    return _md(["1−α", "Method", *(c[1] for c in columns)], body, left=2)


def spread_note(rows: Sequence[dict]) -> str:
    """How to read the cells: number of seeds, which spread, what the parentheses and bold mean."""
    n = max((r.get("n_seeds", 1) for r in rows), default=1)
    sp = rows[0]["stats"]["set_size"].get("spread", "std") if rows else "std"
    what = "± sample std (ddof=1)" if sp == "std" else "[min–max]"
    seeds = (
        f"Mean over {n} seeds, {what} across seeds (rates: percentage points)"
        + ("; rows without a spread have one seed" if min(r.get("n_seeds", 1) for r in rows) == 1 else "")
        if n > 1
        else "One seed per method (no spread)"
    )
    return f"{seeds}; in parentheses the relative change against UA, (x − UA) / UA; bold = better than UA"


CAPTIONS = {
    "table1": "Comparative evaluations using 1−α = {cov} during both fine-tuning and validation.",
    "table2": "Evaluation of fine-tuned models on unseen test-time coverage thresholds 1−α (trained at {cov}).",
    "table3": "Evaluation under various values of λ with 1−α = {cov} during fine-tuning and validation.",
    "table4": "Evaluation in OOD scenarios (D′, minicity) using 1−α = {cov} during fine-tuning and validation; "
    "δ calibrated on D.",
}


def render_table(name: str, table: dict, cov: float, n_val: int | None = None) -> str:
    """One of the four tables as Markdown with its caption (paper wording) and the spread note."""
    title = {"table1": "Table 1", "table2": "Table 2", "table3": "Table 3", "table4": "Table 4"}[name]
    cap = CAPTIONS[name].format(cov=f"{cov:g}")
    if name == "table2":
        rows = [r for b in table["levels"] for r in b["rows"]]
        body = level_table(table["levels"])
    else:
        rows = table["rows"]
        body = method_table(rows)
    where = f" {n_val} scenarios." if n_val else ""
    full = f" {FULL_SETS_NOTE}." if any(r.get("full_sets") for r in rows) else ""
    diffs = f"\n{differences_line(table['differences'])}\n" if table.get("differences") else ""
    return f"**{title}.** {cap}{where}\n\n{body}\n\n_{spread_note(rows)}.{full}_\n{diffs}"


DIFF_LABELS = (("set_size", "set size", 1.0, ""), ("help_rate", "help rate", 100.0, " pts"),
               ("verification_rate", "verification rate", 100.0, " pts"), ("coverage", "coverage", 100.0, " pts"))


def differences_line(d: dict) -> str:
    """'CoFine − UA (paired 95 % bootstrap CI ...): set size −0.031 [−0.052, −0.010], ...' for Table 1."""
    parts = []
    for key, label, scale, unit in DIFF_LABELS:
        c = d["ci"].get(key)
        if c is None:
            continue
        sign = "" if c["lo"] <= 0 <= c["hi"] else " (excludes 0)"
        parts.append(f"{label} {c['diff'] * scale:+.3f}{unit} [{c['lo'] * scale:+.3f}, {c['hi'] * scale:+.3f}]{sign}")
    level = next(iter(d["ci"].values()))
    return (
        f"_{d['b']} − {d['a']}, paired {level['level']:.0%} bootstrap interval over {d['seeds']} seed pair(s), "
        f"calibration and validation scenarios ({level['n_boot']} replicates): {'; '.join(parts)}._"
    )
