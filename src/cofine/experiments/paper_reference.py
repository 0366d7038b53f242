"""The paper's own Table 1 (§4.2, Gemma3-1B, 400 validation scenarios), quoted for side-by-side reading.

These are the published numbers, not results of this code; the report prints them under a heading that
says so, next to the table the run computed.
"""

from __future__ import annotations

PAPER_NOTE = (
    "Quoted from the paper (Table 1: Gemma3-1B, 4,000 training / 400 calibration / 400 validation scenarios, "
    "1−α = 0.95, mean of three runs; the paper reports UI at 100% help rate and set size 6 in the text)."
)

# The paper's relative changes of CoFine (Ours) against UA, in percent, (x − UA) / UA as printed in its
# Tables 1–4 (set size, help rate), and the absolute Table 1 / Table 4 values the comparison sentences cite.
PAPER_REL = {
    "table1": {"set_size": -2.54, "help_rate": -23.67, "coverage": 0.0, "verification_rate": 21.05},
    "table2": {0.85: {"set_size": -2.71, "help_rate": -72.45}, 0.9: {"set_size": -2.76, "help_rate": -39.20},
               0.96: {"set_size": -0.45, "help_rate": -7.36}},
    "table3": {0.5: {"set_size": -0.63, "help_rate": -9.82}, 0.3: {"set_size": -2.56, "help_rate": -20.55},
               0.1: {"set_size": -2.54, "help_rate": -23.67}},
    "table4": {"set_size": -5.22, "help_rate": -48.67},
}
PAPER_TABLE1_VALUES = {
    "pretrained": {"set_size": 6.0, "help_rate": 1.0, "coverage": 1.0, "verification_rate": 0.0},
    "ua": {"set_size": 1.138, "help_rate": 0.127, "coverage": 0.987, "verification_rate": 0.412},
    "ours": {"set_size": 1.109, "help_rate": 0.097, "coverage": 0.987, "verification_rate": 0.498},
}


def paper_table1() -> str:
    """The paper's Table 1 as Markdown, in its own precision (rates without trailing zeros)."""
    from cofine.experiments.tables import COLUMNS, fmt_rel, markdown

    def cell(row: str, key: str, kind: str, better: int) -> str:
        x = PAPER_TABLE1_VALUES[row][key]
        val = f"{x:.3f}" if kind == "size" else f"{100 * x:.1f}".removesuffix(".0") + "%"
        if row != "ours":
            return val
        rel = PAPER_REL["table1"][key]
        return (f"**{val}**" if rel * better > 0 else val) + fmt_rel(rel)

    labels = {"pretrained": "Pre-trained", "ua": "UA", "ours": "Ours (λ=0.1)"}
    body = [[lab, *(cell(r, k, kind, b) for k, _, kind, b in COLUMNS)] for r, lab in labels.items()]
    return markdown(["Method", *(c[1] for c in COLUMNS)], body)
