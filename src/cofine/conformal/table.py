"""Plain-text tables in the layout of the paper's Tables 1–4 (one row per 1−α and/or method)."""

from __future__ import annotations

from collections.abc import Sequence

# (key in a metrics row, header, kind) — kind: "size" (3 decimals) or "pct" (percent, 1 decimal)
PAPER_COLUMNS: tuple[tuple[str, str, str], ...] = (
    ("set_size", "Set Size ↓", "size"),
    ("help_rate", "Help Rate ↓", "pct"),
    ("coverage", "Coverage", "pct"),
    ("verification_rate", "Verification Rate ↑", "pct"),
)
EXTRA_COLUMNS: tuple[tuple[str, str, str], ...] = (
    ("top1_step_accuracy", "Top-1 (step)", "pct"),
    ("autonomous_success_rate", "Auto-success", "pct"),
    ("empty_step_rate", "Empty sets", "pct"),
)


def format_value(value: object, kind: str) -> str:
    if value is None:
        return "-"
    if kind == "pct":
        return f"{100.0 * float(value):.1f}%"
    if kind == "size":
        return f"{float(value):.3f}"
    if kind == "float":
        return f"{float(value):.4g}"
    return str(value)


def format_table(
    rows: Sequence[dict],
    columns: Sequence[tuple[str, str, str]] = PAPER_COLUMNS + EXTRA_COLUMNS,
    label_key: str | None = None,
    label_header: str = "Method",
    show_coverage_target: bool = True,
) -> str:
    """Format metric rows (dicts from evaluate_sets/sweep_alphas) as an aligned text table.

    First columns: ``1−α`` (from "coverage_target" or "alpha") if ``show_coverage_target``, then
    ``row[label_key]`` if given, then ``columns`` (key, header, kind).
    """
    headers: list[str] = []
    cells: list[list[str]] = [[] for _ in rows]
    if show_coverage_target:
        headers.append("1−α")
        for r, row in zip(cells, rows, strict=True):
            target = row.get("coverage_target")
            if target is None and row.get("alpha") is not None:
                target = 1.0 - float(row["alpha"])
            r.append("-" if target is None else f"{float(target):.3g}")
    if label_key is not None:
        headers.append(label_header)
        for r, row in zip(cells, rows, strict=True):
            r.append(str(row.get(label_key, "")))
    for key, header, kind in columns:
        headers.append(header)
        for r, row in zip(cells, rows, strict=True):
            r.append(format_value(row.get(key), kind))
    widths = [max([len(h)] + [len(r[i]) for r in cells]) for i, h in enumerate(headers)]
    lines = [
        "  ".join(
            h.ljust(w) if i == 0 else h.rjust(w) for i, (h, w) in enumerate(zip(headers, widths, strict=True))
        )
    ]
    lines.append("  ".join("-" * w for w in widths))
    for r in cells:
        lines.append(
            "  ".join(
                c.ljust(w) if i == 0 else c.rjust(w) for i, (c, w) in enumerate(zip(r, widths, strict=True))
            )
        )
    return "\n".join(lines)
