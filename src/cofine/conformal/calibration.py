"""Split conformal calibration (paper §3.1, Algorithm 1, eq. 2) and prediction sets (eq. 1). Pure numpy.

Scores of one scenario are an (H, K) table: row t holds g(· | ℓ(t)) over that step's options. Steps
may offer different numbers of options: a row with fewer than K options is padded with NaN
(:func:`pad_rows`), and a NaN is never in a set, never the top option and never the right one.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import asdict, dataclass

import numpy as np

from cofine.errors import CofineError
from cofine.labels import MAX_OPTIONS, MIN_OPTIONS, pad_rows  # noqa: F401  (re-exported)

# (D+1)(1-α) within this of an integer counts as that integer: 10*(1-0.7) = 3.0000000000000004 must give k=3
_CEIL_TOL = 1e-9


def check_alpha(alpha: float) -> float:
    """α must lie strictly inside (0, 1) (paper §2: 1−α ∈ (0, 1))."""
    try:
        a = float(alpha)
    except (TypeError, ValueError):
        raise CofineError(f"alpha {alpha!r} is not a number; pass e.g. --alpha 0.05") from None
    if not (0.0 < a < 1.0) or math.isnan(a):
        raise CofineError(
            f"alpha {alpha} is outside (0, 1); pass e.g. --alpha 0.05 for 1-alpha = 0.95 coverage"
        )
    return a


def option_counts(probs: np.ndarray) -> np.ndarray:
    """K of each row of a NaN-padded table: (N, K) -> (N,)."""
    return (~np.isnan(probs)).sum(axis=1)


def check_score_lists(probs_list: Sequence[np.ndarray], actions_list: Sequence[np.ndarray]) -> None:
    """One (H_i, K) score table per scenario and one action sequence of length H_i ≥ 1 for each; every row
    has its own K in MIN_OPTIONS..MAX_OPTIONS options (NaN after them) and its action indexes one of them,
    else CofineError naming the first scenario and step that does not fit."""
    if len(probs_list) != len(actions_list):
        raise CofineError(
            f"{len(probs_list)} score tables but {len(actions_list)} action sequences; they must match"
        )
    for i, (p, a) in enumerate(zip(probs_list, actions_list, strict=True)):
        p = np.asarray(p)
        if p.ndim != 2 or p.shape[0] != len(a) or len(a) == 0:
            raise CofineError(
                f"scenario {i}: scores of shape {p.shape} do not fit its {len(a)} steps; expected one row per "
                "step (H, K), H = len(actions) >= 1"
            )
        nan = np.isnan(p)
        if not nan.any():  # every step offers all K columns
            if not MIN_OPTIONS <= p.shape[1] <= MAX_OPTIONS:
                raise CofineError(
                    f"scenario {i}: scores of width {p.shape[1]}; a step offers {MIN_OPTIONS}..{MAX_OPTIONS} options"
                )
            k = np.full(len(a), p.shape[1])
        else:
            k = (~nan).sum(axis=1)  # (H,)
            if np.any(nan[:, :-1] & ~nan[:, 1:]):
                t = int(np.flatnonzero((nan[:, :-1] & ~nan[:, 1:]).any(axis=1))[0])
                raise CofineError(f"scenario {i} step {t}: a missing score before a present one; pad rows at the end")
            if np.any(k < MIN_OPTIONS):
                t = int(np.flatnonzero(k < MIN_OPTIONS)[0])
                raise CofineError(f"scenario {i} step {t}: {int(k[t])} option(s), a step needs at least {MIN_OPTIONS}")
        acts = np.asarray(a)
        bad = (acts < 0) | (acts >= k)
        if bad.any():
            t = int(np.flatnonzero(bad)[0])
            raise CofineError(
                f"scenario {i} step {t}: the right option's index {int(acts[t])} is outside its {int(k[t])} "
                f"options 0..{int(k[t]) - 1}"
            )


def true_action_scores(probs_list: Sequence[np.ndarray], actions_list: Sequence[np.ndarray]) -> np.ndarray:
    """min_t g(τᵢ(t) | ℓᵢ(t)) for every scenario i — the conformity score inside eq. 2. Returns (D,)."""
    check_score_lists(probs_list, actions_list)
    if not probs_list:
        return np.zeros(0)
    probs = stack_tables(probs_list)  # (N, K)
    acts = np.concatenate([np.asarray(a, dtype=np.int64) for a in actions_list])  # (N,)
    lengths = np.array([len(a) for a in actions_list])  # (D,)
    starts = np.concatenate([[0], np.cumsum(lengths)[:-1]])  # (D,)
    g_true = probs[np.arange(len(acts)), acts]  # (N,)
    return np.minimum.reduceat(g_true, starts)  # (D,)


def stack_tables(probs_list: Sequence[np.ndarray]) -> np.ndarray:
    """The steps of all scenarios as one (N, max K) float64 table (NaN-padded where K differs)."""
    tables = [np.asarray(p, dtype=np.float64) for p in probs_list]
    width = max(t.shape[1] for t in tables)
    if all(t.shape[1] == width for t in tables):
        return np.concatenate(tables)
    return np.concatenate([np.pad(t, ((0, 0), (0, width - t.shape[1])), constant_values=np.nan) for t in tables])


def nonconformity(probs_list: Sequence[np.ndarray], actions_list: Sequence[np.ndarray]) -> np.ndarray:
    """Eq. 2: r̄ᵢ = 1 − min_t g(τᵢ(t) | ℓᵢ(t)) for each calibration scenario. Returns (D,)."""
    return 1.0 - true_action_scores(probs_list, actions_list)


def conformal_rank(n: int, alpha: float) -> int:
    """k = ⌈(n+1)(1−α)⌉, robust to float error in the product (e.g. 10·(1−0.7) → 3, not 4)."""
    x = (n + 1) * (1.0 - check_alpha(alpha))
    r = round(x)
    return int(r) if abs(x - r) <= _CEIL_TOL * max(1.0, x) else math.ceil(x)


def min_calibration_size(alpha: float) -> int:
    """The smallest D with k = ⌈(D+1)(1−α)⌉ ≤ D, i.e. D ≥ (1−α)/α; below it every set is full."""
    return math.ceil((1 - alpha) / alpha - _CEIL_TOL)


def conformal_quantile(scores: np.ndarray, alpha: float) -> tuple[float, int]:
    """Algorithm 1 line 3: q̂ = the k-th smallest score, k = ⌈(D+1)(1−α)⌉ (exact order statistic).

    Returns (q̂, k). If k > D the quantile is +∞ in theory; we return q̂ = 1.0 (so δ = 1 − q̂ = 0 and
    every prediction set is the full action set) and the caller can tell from k > len(scores).
    """
    scores = np.asarray(scores, dtype=np.float64)  # (D,)
    n = scores.shape[0]
    if n == 0:
        raise CofineError(
            "the calibration set is empty; score a calibration dataset with at least one scenario"
        )
    k = conformal_rank(n, alpha)
    if k > n:
        return 1.0, k
    return float(np.partition(scores, k - 1)[k - 1]), k


@dataclass(frozen=True)
class Calibration:
    """Result of Algorithm 1: δ = 1 − q̂ used by eq. 1. ``n`` = D, ``full_sets`` = (k > D)."""

    alpha: float
    delta: float
    qhat: float
    k: int
    n: int
    full_sets: bool

    def to_dict(self) -> dict:
        return asdict(self)

    def row(self) -> dict:
        """The calibration columns of a metrics row (``sweep_alphas``, ``cofine evaluate``)."""
        return {"alpha": self.alpha, "coverage_target": 1.0 - self.alpha, "qhat": self.qhat, "k": self.k,
                "n_cal": self.n, "full_sets": self.full_sets}

    @classmethod
    def from_dict(cls, d: dict) -> Calibration:
        try:
            return cls(
                alpha=float(d["alpha"]),
                delta=float(d["delta"]),
                qhat=float(d["qhat"]),
                k=int(d["k"]),
                n=int(d["n"]),
                full_sets=bool(d.get("full_sets", int(d["k"]) > int(d["n"]))),
            )
        except KeyError as e:
            raise CofineError(f"calibration record lacks key {e}; re-run cofine calibrate") from None
        except (TypeError, ValueError) as e:
            raise CofineError(
                f"calibration record has a value that is not a number ({e}); re-run cofine calibrate"
            ) from None


def calibrate(
    probs_list: Sequence[np.ndarray], actions_list: Sequence[np.ndarray], alpha: float
) -> Calibration:
    """Algorithm 1 (ComputeConformalThreshold): eq. 2 scores, q̂ = Quantile_{1−α}, δ = 1 − q̂."""
    return calibrate_scores(true_action_scores(probs_list, actions_list), alpha)


def calibrate_scores(conformity: np.ndarray, alpha: float) -> Calibration:
    """Algorithm 1 lines 3–4 from conformity scores sᵢ = min_t g(τᵢ(t)|ℓᵢ(t)) = 1 − r̄ᵢ, shape (D,).

    δ is taken exactly as the sᵢ at rank k (not as 1 − (1 − sᵢ), which can round above sᵢ and drop that
    scenario's true action from its own set). When k > D it returns δ = 0 with ``full_sets=True``
    (no warning: callers that must tell the user print :func:`full_sets_message`).
    """
    alpha = check_alpha(alpha)
    s = np.asarray(conformity, dtype=np.float64)  # (D,)
    n = s.shape[0]
    if n == 0:
        raise CofineError(
            "the calibration set is empty; score a calibration dataset with at least one scenario"
        )
    qhat, k = conformal_quantile(1.0 - s, alpha)
    if k > n:
        return Calibration(alpha=alpha, delta=0.0, qhat=1.0, k=k, n=n, full_sets=True)
    delta = float(-np.partition(-s, k - 1)[k - 1])  # k-th largest s = k-th smallest r̄, mapped exactly
    return Calibration(alpha=alpha, delta=delta, qhat=qhat, k=k, n=n, full_sets=False)


def full_sets_message(cal: Calibration) -> str | None:
    """Why every prediction set of ``cal`` is the full action set (k > D), in words; None when it is not."""
    if not cal.full_sets:
        return None
    return (
        f"calibration set of D={cal.n} scenarios is too small for 1-alpha={1 - cal.alpha:g} "
        f"(k={cal.k} > D): delta = 0, every prediction set is the full action set; use at least "
        f"{min_calibration_size(cal.alpha)} calibration scenarios"
    )


def prediction_sets(probs: np.ndarray, delta: float) -> np.ndarray:
    """Eq. 1: C(t) = {a ∈ A(t) : g(a | ℓ(t)) ≥ δ}. ``probs`` (N, K), NaN where a step has fewer options,
    → bool mask (N, K); a padded option is never in a set, even at δ = 0; a row may be empty."""
    probs = np.asarray(probs, dtype=np.float64)
    if probs.ndim != 2 or not MIN_OPTIONS <= probs.shape[1] <= MAX_OPTIONS:
        raise CofineError(
            f"scores of shape {probs.shape} are not (N, K) with {MIN_OPTIONS} <= K <= {MAX_OPTIONS} options"
        )
    return probs >= float(delta)  # (N, K); NaN >= δ is False
