"""Paired bootstrap confidence intervals for a difference of §4.1 metrics between two methods. Pure numpy.

Table 1's "CoFine vs UA" difference is a difference of two random quantities: each method's models
(one per seed) are calibrated on a calibration draw (Algorithm 1) and evaluated on a validation draw.
The interval here resamples all three sources at once, paired between the methods:

    for b = 1..B:  seeds* ~ seeds (with replacement), cal* ~ M_cal scenarios, val* ~ validation scenarios
                   for each s in seeds*:  δ_m = Alg. 1 on cal* with model (m, s);  x_m,s = metric on val* at δ_m
                   d_b = mean_s x_B,s − mean_s x_A,s
    CI = the (1 − level)/2 and (1 + level)/2 percentiles of d_1..d_B

Re-drawing the calibration and validation scenarios in every replicate stands in for giving each seed
its own calibration and validation sets: the interval includes the variance of those draws, not only
that of the seeds. Both methods see the same resampled scenarios (paired), so the scenario-to-scenario
variance they share cancels. Scenario i is the same scenario for both methods; its steps may differ
(``cal_actions_b`` / ``val_actions_b``: e.g. another expert's plan of the same scenario), since every
metric counts per scenario or per step of each method's own steps.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from cofine.conformal.calibration import calibrate_scores, stack_tables, true_action_scores
from cofine.errors import CofineError

DIFF_METRICS = ("set_size", "help_rate", "verification_rate", "coverage")


RESAMPLED = ("seeds", "cal", "val")  # the sources of variation the bootstrap draws with replacement


@dataclass(frozen=True)
class ModelScores:
    """One model's scores: calibration and validation, (H_i, K) per scenario, same scenarios for every model."""

    cal: Sequence[np.ndarray]
    val: Sequence[np.ndarray]


@dataclass(frozen=True)
class DifferenceCI:
    """B − A of one metric: the point estimate on the data as drawn and its bootstrap interval."""

    metric: str
    diff: float
    lo: float
    hi: float
    level: float
    n_boot: int

    def excludes_zero(self) -> bool:
        return self.lo > 0 or self.hi < 0

    def to_dict(self) -> dict:
        return {"metric": self.metric, "diff": self.diff, "lo": self.lo, "hi": self.hi, "level": self.level, "n_boot": self.n_boot}


@dataclass(frozen=True)
class _Steps:
    """One model's validation steps flattened once: probabilities, the expert action's, scenario index."""

    probs: np.ndarray  # (T, K), NaN where a step has fewer options (never in a set)
    true: np.ndarray  # (T,) g(a*_t | ℓ(t)) of the expert action
    scenario: np.ndarray  # (T,) index of the step's scenario in 0..D-1
    steps: np.ndarray  # (D,) H_i

    @classmethod
    def of(cls, val: Sequence[np.ndarray], val_actions: Sequence[np.ndarray]) -> _Steps:
        probs = stack_tables(val)  # (T, K)
        acts = np.concatenate([np.asarray(a) for a in val_actions])  # (T,)
        steps = np.array([len(a) for a in val_actions])  # (D,)
        return cls(probs, probs[np.arange(len(acts)), acts], np.repeat(np.arange(len(steps)), steps), steps)


def _per_scenario(steps: _Steps, delta: float) -> np.ndarray:
    """(D, 5) per validation scenario: summed |C(t)|, helped steps, steps, covered at every step, all singletons."""
    size = (steps.probs >= delta).sum(axis=1)  # (T,)
    d = len(steps.steps)

    def per(x: np.ndarray) -> np.ndarray:  # (T,) -> (D,) float sum over each scenario's steps
        return np.bincount(steps.scenario, weights=x, minlength=d)

    missed = per(steps.true < delta)  # steps whose set lacks the expert action
    return np.stack([per(size), per(size > 1), steps.steps, missed == 0, per(size != 1) == 0], axis=1).astype(float)


def _metrics(stats: np.ndarray, weights: np.ndarray) -> dict[str, float]:
    """§4.1 metrics of validation scenarios weighted by how often the bootstrap drew each (D,)."""
    tot = weights @ stats  # (5,)
    n = weights.sum()
    return {
        "set_size": tot[0] / tot[2],
        "help_rate": tot[1] / tot[2],
        "coverage": tot[3] / n,
        "verification_rate": tot[4] / n,
    }


def _delta(conformity: np.ndarray, counts: np.ndarray, alpha: float) -> float:
    return calibrate_scores(np.repeat(conformity, counts), alpha).delta  # a full-set draw gives δ = 0


def paired_difference_ci(
    a: Sequence[ModelScores],
    b: Sequence[ModelScores],
    cal_actions: Sequence[np.ndarray],
    val_actions: Sequence[np.ndarray],
    alpha: float,
    *,
    metrics: Sequence[str] = DIFF_METRICS,
    n_boot: int = 1000,
    level: float = 0.95,
    seed: int = 0,
    resample: Sequence[str] = RESAMPLED,
    cal_actions_b: Sequence[np.ndarray] | None = None,
    val_actions_b: Sequence[np.ndarray] | None = None,
) -> dict[str, DifferenceCI]:
    """CI of mean_seeds(B) − mean_seeds(A) for each metric at 1 − α (see the module docstring).

    ``a`` and ``b`` hold one ModelScores per seed (seed s of A is paired with seed s of B); every model
    is scored on the same calibration and validation scenarios, A with the given expert actions and B
    with ``cal_actions_b`` / ``val_actions_b`` where its steps are others (None: the same as A's).
    ``resample`` names the sources drawn with replacement (the others stay as drawn): one source alone
    shows how much of the interval's width it accounts for.
    """
    if not set(resample) <= set(RESAMPLED):
        raise CofineError(f"resample {list(resample)}: choose from {', '.join(RESAMPLED)}")
    if not a or len(a) != len(b):
        raise CofineError(f"paired bootstrap needs the same number (>= 1) of seeds for both methods, got {len(a)} and {len(b)}")
    unknown = [m for m in metrics if m not in DIFF_METRICS]
    if unknown:
        raise CofineError(f"unknown metrics {unknown}; choose from {', '.join(DIFF_METRICS)}")
    cal_b = cal_actions if cal_actions_b is None else cal_actions_b
    val_b = val_actions if val_actions_b is None else val_actions_b
    if len(cal_b) != len(cal_actions) or len(val_b) != len(val_actions):
        raise CofineError(f"paired bootstrap needs the same scenarios for both methods: {len(cal_actions)} and "
                          f"{len(cal_b)} calibration, {len(val_actions)} and {len(val_b)} validation scenarios")
    acts = {"a": (cal_actions, val_actions), "b": (cal_b, val_b)}
    conf = {(k, s): true_action_scores(m.cal, acts[k][0]) for k, ms in (("a", a), ("b", b)) for s, m in enumerate(ms)}
    val = {(k, s): _Steps.of(m.val, acts[k][1]) for k, ms in (("a", a), ("b", b)) for s, m in enumerate(ms)}
    n_seed, n_cal, n_val = len(a), len(cal_actions), len(val_actions)

    def diff(seed_counts: np.ndarray, cal_counts: np.ndarray, val_w: np.ndarray) -> dict[str, float]:
        sums = {"a": dict.fromkeys(metrics, 0.0), "b": dict.fromkeys(metrics, 0.0)}
        for s in np.flatnonzero(seed_counts):
            for k in ("a", "b"):
                stats = _per_scenario(val[k, s], _delta(conf[k, s], cal_counts, alpha))
                for m, v in _metrics(stats, val_w).items():
                    if m in sums[k]:
                        sums[k][m] += seed_counts[s] * v
        total = seed_counts.sum()
        return {m: (sums["b"][m] - sums["a"][m]) / total for m in metrics}

    point = diff(np.ones(n_seed, int), np.ones(n_cal, int), np.ones(n_val))
    rng = np.random.default_rng(seed)
    draws = {m: np.empty(n_boot) for m in metrics}
    for i in range(n_boot):
        counts = [np.bincount(rng.integers(0, n, n), minlength=n) if src in resample else np.ones(n, int)
                  for src, n in zip(RESAMPLED, (n_seed, n_cal, n_val), strict=True)]  # one draw each, in order
        d = diff(counts[0], counts[1], counts[2].astype(float))
        for m in metrics:
            draws[m][i] = d[m]
    q = (1 - level) / 2
    return {
        m: DifferenceCI(m, float(point[m]), float(np.quantile(draws[m], q)), float(np.quantile(draws[m], 1 - q)), level, n_boot)
        for m in metrics
    }
