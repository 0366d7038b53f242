"""Option labels (the tokens an LLM answers with when a step offers K options) and ragged option tables.

Option i of a step is labelled ``LABELS[i]``: the digits "0".."9", then the capital letters "A".."Z".
A step with K options uses the first K labels, so the paper's six BabyAI actions keep "0".."5". Each
label must be one token of the model's tokenizer after the answer prefix (checked when the model loads,
:func:`cofine.scoring.check_option_tokens`), because g(a | ℓ) is read off the next-token logits there.
K runs from ``MIN_OPTIONS`` (a choice needs two) to ``MAX_OPTIONS`` (the labels there are).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from cofine.errors import CofineError

LABELS: tuple[str, ...] = tuple("0123456789ABCDEFGHIJKLMNOPQRSTUVWXYZ")
MIN_OPTIONS = 2
MAX_OPTIONS = len(LABELS)


def check_num_options(k: object, where: str) -> int:
    """K as an int if MIN_OPTIONS <= K <= MAX_OPTIONS, else a CofineError naming ``where`` and the fix."""
    if isinstance(k, bool) or not isinstance(k, int):
        raise CofineError(f"{where}: the number of options must be an integer, got {k!r}")
    if k < MIN_OPTIONS:
        raise CofineError(
            f"{where}: {k} option(s); a step needs at least {MIN_OPTIONS} options to choose from "
            "(a step with one option is no decision: leave it out of the episode)"
        )
    if k > MAX_OPTIONS:
        raise CofineError(
            f"{where}: {k} options, more than the {MAX_OPTIONS} labels 0-9, A-Z; offer at most "
            f"{MAX_OPTIONS} options per step (e.g. the expert's option plus a sample of the others)"
        )
    return k


def labels_for(k: int) -> tuple[str, ...]:
    """The labels of a step with ``k`` options: ``LABELS[:k]``."""
    return LABELS[: check_num_options(k, "labels_for")]


def pad_rows(rows: Sequence[Sequence[float]]) -> np.ndarray:
    """Ragged rows g(· | ℓ(t)) (one per step, each of its own K) as one (H, max K) float64 table, NaN-padded."""
    width = max((len(r) for r in rows), default=0)
    out = np.full((len(rows), width), np.nan)  # (H, K)
    for t, r in enumerate(rows):
        out[t, : len(r)] = r
    return out
