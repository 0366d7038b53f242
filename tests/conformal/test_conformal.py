"""Algorithm 1 / eq. 1–2 on hand-written score tables with known δ, k and sets."""

from __future__ import annotations

import sys
import warnings

import numpy as np
import pytest

from cofine.conformal import (
    Calibration,
    calibrate,
    calibrate_scores,
    conformal_quantile,
    conformal_rank,
    full_sets_message,
    nonconformity,
    prediction_sets,
)
from cofine.errors import CofineError


def _table(true_scores: list[list[float]], actions: list[list[int]]):
    """Score tables where the true action at each step gets the given score, the rest spread evenly."""
    probs_list, actions_list = [], []
    for ss, aa in zip(true_scores, actions, strict=True):
        p = np.zeros((len(ss), 6))
        for t, (s, a) in enumerate(zip(ss, aa, strict=True)):
            p[t, :] = (1.0 - s) / 5.0
            p[t, a] = s
        probs_list.append(p)
        actions_list.append(np.array(aa))
    return probs_list, actions_list


# four calibration scenarios, conformity min_t g = 0.9, 0.7, 0.4, 0.2  →  r̄ = 0.1, 0.3, 0.6, 0.8
CAL = _table([[0.95, 0.9], [0.7], [0.8, 0.4, 0.6], [0.2, 0.99]], [[0, 1], [2], [3, 4, 5], [1, 1]])


def test_nonconformity_is_one_minus_min_true_score():
    r = nonconformity(*CAL)
    np.testing.assert_allclose(r, [0.1, 0.3, 0.6, 0.8], atol=1e-12)
    assert r.shape == (4,)


@pytest.mark.parametrize(
    "alpha,k,delta",
    [
        (0.25, 4, 0.2),  # ceil(5 * 0.75) = 4
        (0.4, 3, 0.4),  # ceil(5 * 0.6) = 3
        (0.5, 3, 0.4),  # ceil(2.5) = 3
        (0.6, 2, 0.7),  # 5 * 0.4 = 2 exactly
        (0.79, 2, 0.7),  # ceil(1.05) = 2
        (0.8, 1, 0.9),  # 5 * 0.2 = 1
    ],
)
def test_calibrate_known_delta(alpha, k, delta):
    cal = calibrate(*CAL, alpha)
    assert (cal.k, cal.n, cal.full_sets) == (k, 4, False)
    assert cal.delta == delta  # exact: δ is the conformity score itself
    assert cal.qhat == pytest.approx(1 - delta)


def test_k_greater_than_d_flags_full_sets_without_warning():
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # a pure function: the flag is the result, callers tell the user
        cal = calibrate(*CAL, 0.1)  # ceil(5 * 0.9) = 5 > 4
        assert calibrate_scores(np.array([0.5, 0.6]), 0.05).full_sets
    assert cal.full_sets and cal.k == 5 and cal.delta == 0.0 and cal.qhat == 1.0
    sets = prediction_sets(np.vstack(CAL[0]), cal.delta)
    assert sets.all()
    assert full_sets_message(cal) == (
        "calibration set of D=4 scenarios is too small for 1-alpha=0.9 (k=5 > D): delta = 0, every "
        "prediction set is the full action set; use at least 9 calibration scenarios"
    )
    assert full_sets_message(calibrate(*CAL, 0.4)) is None


def test_float_ceil_edge_cases():
    # (n+1)(1-α) that is an integer in exact arithmetic but lands just above it in floats
    assert (9 + 1) * (1 - 0.7) > 3  # the trap is real
    assert conformal_rank(9, 0.7) == 3
    assert (19 + 1) * (1 - 0.95) > 1
    assert conformal_rank(19, 0.95) == 1
    assert conformal_rank(400, 0.05) == 381  # 401 * 0.95 = 380.95
    assert conformal_rank(399, 0.05) == 380  # 400 * 0.95 = 380 exactly
    assert conformal_rank(18, 0.05) == 19  # > D: full sets
    assert conformal_rank(19, 0.05) == 19


def test_quantile_is_exact_order_statistic():
    rng = np.random.default_rng(0)
    for _ in range(300):
        n = int(rng.integers(1, 60))
        alpha = float(rng.choice([0.01, 0.05, 0.1, 0.15, 0.3, 0.5, 0.7, 0.9]))
        scores = rng.random(n)
        q, k = conformal_quantile(scores, alpha)
        brute_k = next(j for j in range(1, n + 3) if j >= (n + 1) * (1 - alpha) - 1e-9)
        assert k == brute_k
        if k <= n:
            assert q == sorted(scores)[k - 1]
        else:
            assert q == 1.0


def test_own_true_action_stays_in_its_set_despite_rounding():
    # 1 - (1 - 0.3) = 0.30000000000000004 > 0.3: a naive δ would drop the rank-k scenario's own true action
    assert 1 - (1 - 0.3) > 0.3
    probs, acts = _table([[0.3], [0.9], [0.8]], [[0], [1], [2]])
    cal = calibrate(probs, acts, 0.25)  # k = ceil(4 * 0.75) = 3 → the 0.3 scenario
    assert cal.k == 3 and cal.delta == 0.3
    assert prediction_sets(probs[0], cal.delta)[0, 0]


def test_prediction_sets_eq1_including_ties_and_empty():
    probs = np.array(
        [
            [0.5, 0.3, 0.2, 0.0, 0.0, 0.0],
            [0.25, 0.25, 0.25, 0.25, 0.0, 0.0],
            [0.0, 0.0, 0.0, 0.0, 0.0, 1.0],
        ]
    )
    sets = prediction_sets(probs, 0.3)
    assert sets.dtype == bool and sets.shape == (3, 6)
    np.testing.assert_array_equal(sets[0], [True, True, False, False, False, False])  # 0.3 ≥ 0.3 included
    assert not sets[1].any()  # empty set: every score below δ
    np.testing.assert_array_equal(sets[2], [False] * 5 + [True])
    assert prediction_sets(probs, 0.0).all()
    assert prediction_sets(probs[:, :5], 0.3).shape == (3, 5)  # any K from 2 up
    with pytest.raises(CofineError, match="K"):
        prediction_sets(probs[:, :1], 0.3)  # one option is no choice


@pytest.mark.parametrize("alpha", [0.0, 1.0, -0.1, 1.5, float("nan"), "x"])
def test_alpha_bounds(alpha):
    with pytest.raises(CofineError, match="alpha"):
        calibrate(*CAL, alpha)


def test_empty_calibration_set():
    with pytest.raises(CofineError, match="empty"):
        calibrate([], [], 0.05)


def test_mismatched_shapes_rejected():
    with pytest.raises(CofineError):
        calibrate([np.full((2, 6), 1 / 6)], [np.array([0, 1, 2])], 0.5)


def test_calibration_roundtrip_dict():
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        cal = calibrate(*CAL, 0.4)
    d = cal.to_dict()
    assert d == {"alpha": 0.4, "delta": 0.4, "qhat": cal.qhat, "k": 3, "n": 4, "full_sets": False}
    assert Calibration.from_dict(d) == cal
    with pytest.raises(CofineError):
        Calibration.from_dict({"alpha": 0.4})


def test_conformal_never_imports_torch_or_transformers():
    import subprocess

    code = (
        "import sys, cofine.conformal, cofine.scores_file; "
        "bad = [m for m in sys.modules if m.split('.')[0] in ('torch', 'transformers')]; "
        "sys.exit(1 if bad else 0)"
    )
    assert subprocess.run([sys.executable, "-c", code]).returncode == 0
