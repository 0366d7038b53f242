"""Statistical check of the split-conformal guarantee on synthetic exchangeable scenarios.

For exchangeable scenarios with distinct scores, E[coverage] = k/(D+1) ∈ [1−α, 1−α + 1/(D+1)].
"""

from __future__ import annotations

import numpy as np
import pytest

from cofine.conformal import calibrate_scores, evaluate_sets, true_action_scores


def _synthetic_pool(n: int, rng: np.random.Generator):
    """n scenarios with random horizons 1..8 and Dirichlet score tables; expert actions drawn from g."""
    probs_list, actions_list = [], []
    for _ in range(n):
        h = int(rng.integers(1, 9))
        p = rng.dirichlet(np.full(6, 0.4), size=h)  # (h, 6)
        a = np.array([rng.choice(6, p=row) for row in p])  # (h,)
        probs_list.append(p)
        actions_list.append(a)
    return probs_list, actions_list


@pytest.mark.parametrize("alpha,d", [(0.05, 99), (0.1, 60), (0.2, 37)])
def test_mean_coverage_over_random_splits(alpha, d):
    rng = np.random.default_rng(1234)
    n_test, n_splits = 80, 1500
    probs, acts = _synthetic_pool(d + n_test, rng)
    s = true_action_scores(probs, acts)  # (N,) conformity per scenario
    assert len(np.unique(s)) == len(s)  # distinct, so the expectation is exactly k/(D+1)

    # consistency: the coverage of evaluate_sets is "true action in C(t) at every step" = s_i >= δ
    delta0 = calibrate_scores(s[:d], alpha).delta
    res = evaluate_sets(probs[d:], acts[d:], delta0)
    assert res["coverage"] == pytest.approx(np.mean(s[d:] >= delta0))

    covs = np.empty(n_splits)
    for j in range(n_splits):
        perm = rng.permutation(len(s))
        cal = calibrate_scores(s[perm[:d]], alpha)
        covs[j] = np.mean(s[perm[d:]] >= cal.delta)
    k = cal.k
    mean, se = covs.mean(), covs.std(ddof=1) / np.sqrt(n_splits)
    tol = 4 * se
    assert 1 - alpha - tol <= mean <= 1 - alpha + 1 / (d + 1) + tol, (mean, se, k)
    assert abs(mean - k / (d + 1)) <= tol, (mean, k / (d + 1), se)


def test_undercalibrated_threshold_would_fail_the_check():
    """The check above can fail: using the (k-2)-th order statistic gives visibly too little coverage."""
    rng = np.random.default_rng(7)
    d, n_test, n_splits, alpha = 99, 80, 1500, 0.05
    probs, acts = _synthetic_pool(d + n_test, rng)
    s = true_action_scores(probs, acts)
    covs = np.empty(n_splits)
    for j in range(n_splits):
        perm = rng.permutation(len(s))
        k = calibrate_scores(s[perm[:d]], alpha).k
        wrong_delta = -np.sort(-s[perm[:d]])[k - 3]  # (k-2)-th largest: too high a threshold
        covs[j] = np.mean(s[perm[d:]] >= wrong_delta)
    se = covs.std(ddof=1) / np.sqrt(n_splits)
    assert covs.mean() < 1 - alpha - 4 * se
