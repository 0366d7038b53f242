"""Option labels (the tokens an LLM answers with when a step offers K options) and ragged option tables.

A step with K options labels them with one alphabet, in order: the digits "0".."9" for K <= 10 (so
the paper's six BabyAI actions keep "0".."5"), the capitals "A".."Z" for 11 <= K <= 26. Each label must
be one token of the model's tokenizer where the answer starts (checked when the model loads,
:func:`cofine.scoring.check_option_tokens`), because g(a | ℓ) is read off the next-token logits there.
The two alphabets are not mixed in one step: many tokenizers (Gemma's among them) keep a digit apart
from the space before it but merge a letter with it (" A" is one token), so the answer position of
digits and of letters can differ. K runs from ``MIN_OPTIONS`` (a choice needs two) to ``MAX_OPTIONS``.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from cofine.errors import CofineError

DIGITS: tuple[str, ...] = tuple("0123456789")
LETTERS: tuple[str, ...] = tuple("ABCDEFGHIJKLMNOPQRSTUVWXYZ")
ALPHABETS: dict[str, tuple[str, ...]] = {"digits": DIGITS, "letters": LETTERS}
MIN_OPTIONS = 2
MAX_OPTIONS = len(LETTERS)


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
            f"{where}: {k} options, more than the {MAX_OPTIONS} labels A-Z; offer at most "
            f"{MAX_OPTIONS} options per step (e.g. the expert's option plus a sample of the others)"
        )
    return k


def alphabet_of(k: int) -> str:
    """The alphabet of a step with ``k`` options: "digits" for k <= 10, else "letters"."""
    return "digits" if check_num_options(k, "alphabet_of") <= len(DIGITS) else "letters"


def labels_for(k: int) -> tuple[str, ...]:
    """The labels of a step with ``k`` options: "0".."k-1" for k <= 10, else "A".. (k letters)."""
    return ALPHABETS[alphabet_of(k)][:k]


def pad_rows(rows: Sequence[Sequence[float]]) -> np.ndarray:
    """Ragged rows g(· | ℓ(t)) (one per step, each of its own K) as one (H, max K) float64 table, NaN-padded."""
    width = max((len(r) for r in rows), default=0)
    out = np.full((len(rows), width), np.nan)  # (H, K)
    for t, r in enumerate(rows):
        out[t, : len(r)] = r
    return out
