"""``ConformalPredictor``: one object that holds what Algorithm 1 found and applies eq. 1. Pure numpy.

It wraps the pure functions of this package (``calibrate``, ``prediction_sets``, ``evaluate_sets``) for
episodes of any task: calibrate on M_cal, then predict sets and evaluate on other episodes. Scores come
from a scorer (anything with ``score_episodes(episodes) -> [(H_i, K_i) tables]``, as
``cofine.scoring.Scorer``) or are passed in as such tables. It is saved and loaded as the calibration
file of ``cofine calibrate`` (docs/contracts.md), so the CLI and the library read each other's files.

Example (scores passed in, two episodes of K = 2 and K = 4 options):
    >>> import numpy as np
    >>> from cofine.episodes import Episode, Step
    >>> eps = [Episode("a", "g", (Step("q?", ("x", "y"), 0),)), Episode("b", "g", (Step("r?", tuple("wxyz"), 3),))]
    >>> tables = [np.array([[0.9, 0.1]]), np.array([[0.1, 0.1, 0.2, 0.6]])]
    >>> cp = ConformalPredictor(alpha=0.4).calibrate(eps, scores=tables)
    >>> round(cp.delta, 2), cp.k, cp.n
    (0.6, 2, 2)
    >>> cp.predict_sets(np.array([[0.7, 0.3, np.nan], [0.2, 0.5, 0.3]])).tolist()
    [[True, False, False], [False, False, False]]

Reference: Wang, Vorobeychik, Kantaros, *CoFineLLM* (L4DC 2026), §3.1 and Algorithm 1.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Protocol

import numpy as np

from cofine.conformal.calibration import Calibration, calibrate, check_alpha, prediction_sets
from cofine.conformal.calibration_file import calibration_record, read_calibration, write_calibration
from cofine.conformal.metrics import evaluate_sets
from cofine.errors import CofineError


class EpisodeScorer(Protocol):
    """What the predictor needs of a scorer: per episode, its (H_i, K_i) table g(· | ℓ(t))."""

    def score_episodes(self, episodes: Sequence) -> list[np.ndarray]: ...


class ConformalPredictor:
    """Split conformal prediction over episodes (Algorithm 1, eq. 1, §4.1 metrics).

    Args:
        scorer: scores episodes when ``scores`` are not passed (``cofine.scoring.Scorer``); optional.
        alpha: 1 − the coverage level, in (0, 1).
    """

    def __init__(self, scorer: EpisodeScorer | None = None, alpha: float = 0.05):
        self.scorer = scorer
        self.alpha = check_alpha(alpha)
        self.calibration: Calibration | None = None

    # ------------------------------------------------------------ Algorithm 1

    def _scores(self, episodes: Sequence, scores: Sequence[np.ndarray] | None) -> list[np.ndarray]:
        if scores is not None:
            return [np.asarray(s, dtype=np.float64) for s in scores]
        if self.scorer is None:
            raise CofineError("this predictor has no scorer: pass scores= or build it with ConformalPredictor(scorer)")
        return self.scorer.score_episodes(episodes)

    def calibrate(self, episodes: Sequence, scores: Sequence[np.ndarray] | None = None) -> ConformalPredictor:
        """Algorithm 1 on calibration episodes (each step's answer is its true option); returns self."""
        answers = [np.asarray(e.answers) for e in episodes]
        self.calibration = calibrate(self._scores(episodes, scores), answers, self.alpha)
        return self

    def _fitted(self) -> Calibration:
        if self.calibration is None:
            raise CofineError("the predictor is not calibrated yet: call .calibrate(episodes) or ConformalPredictor.load")
        return self.calibration

    @property
    def delta(self) -> float:
        """δ = 1 − q̂: an option is in C(t) when its score is at least δ."""
        return self._fitted().delta

    @property
    def k(self) -> int:
        return self._fitted().k

    @property
    def n(self) -> int:
        return self._fitted().n

    # ------------------------------------------------------------ eq. 1 and §4.1

    def predict_sets(self, scores: np.ndarray | Sequence[np.ndarray]) -> np.ndarray | list[np.ndarray]:
        """C(t) = {a : g(a | ℓ(t)) ≥ δ}: a bool mask of the same shape as a table (N, K), or one per table."""
        delta = self.delta
        if isinstance(scores, np.ndarray) and scores.ndim == 2:
            return prediction_sets(scores, delta)
        return [prediction_sets(np.asarray(s, dtype=np.float64), delta) for s in scores]

    def needs_help(self, probs: np.ndarray) -> bool:
        """Whether a step with scores ``probs`` (K,) asks for help: its set is not a singleton."""
        return int(prediction_sets(np.asarray(probs, dtype=np.float64)[None, :], self.delta).sum()) != 1

    def evaluate(self, episodes: Sequence, scores: Sequence[np.ndarray] | None = None, by_group: bool = True) -> dict:
        """The §4.1 metrics (set size, help rate, coverage, verification rate, ...) on episodes; with
        ``by_group`` also per group under "per_family"."""
        answers = [np.asarray(e.answers) for e in episodes]
        groups = [e.group for e in episodes] if by_group else None
        return evaluate_sets(self._scores(episodes, scores), answers, self.delta, groups)

    # ------------------------------------------------------------ the calibration file

    def save(self, path: str | Path, identity: dict | None = None, overwrite: bool = False) -> None:
        """Write the calibration file (``cofine calibrate``'s format); ``identity`` names the model, adapter,
        prompt style and dataset it holds for (keys of a scores header), checked by the readers."""
        write_calibration(path, calibration_record(self._fitted(), identity or {}, None), overwrite=overwrite)

    @classmethod
    def load(cls, path: str | Path, scorer: EpisodeScorer | None = None) -> ConformalPredictor:
        """A predictor from a calibration file written by ``save`` or ``cofine calibrate``."""
        cal, _ = read_calibration(path)
        out = cls(scorer, cal.alpha)
        out.calibration = cal
        return out

    def __repr__(self) -> str:
        c = self.calibration
        state = "not calibrated" if c is None else f"delta={c.delta:.4g}, n={c.n}, k={c.k}"
        return f"ConformalPredictor(alpha={self.alpha:g}, {state})"
