"""The paper's own Table 1 (§4.2, Gemma3-1B, 400 validation scenarios), quoted for side-by-side reading.

These are the published numbers, not results of this code; the report prints them under a heading that
says so, next to the table the run computed.
"""

from __future__ import annotations

PAPER_TABLE1 = """| Method | Set Size ↓ | Help Rate ↓ | Coverage | Verification Rate ↑ |
|:--|--:|--:|--:|--:|
| Pre-trained | 6.000 | 100% | 100% | 0% |
| UA | 1.138 | 12.7% | 98.7% | 41.2% |
| Ours (λ=0.1) | **1.109** (-2.54%) | **9.7%** (-23.67%) | 98.7% (+0%) | **49.8%** (+21.05%) |"""

PAPER_NOTE = (
    "Quoted from the paper (Table 1: Gemma3-1B, 4,000 training / 400 calibration / 400 validation scenarios, "
    "1−α = 0.95, mean of three runs; the paper reports UI at 100% help rate and set size 6 in the text)."
)
