"""§4.1 metrics on a hand-written validation table with hand-computed answers."""

from __future__ import annotations

import numpy as np
import pytest

from cofine.cli.evaluate import text_table
from cofine.conformal import calibrate, evaluate_sets, per_action_top1, sweep_alphas
from cofine.errors import CofineError

Z = [0.0, 0.0, 0.0]
# δ = 0.3 below; per step: C(t), true action, |C|
VAL = [
    # V1 (A): {0} ∋ 0 ; {1, 2} ∋ 2
    (np.array([[0.7, 0.2, 0.1, *Z], [0.1, 0.5, 0.4, *Z]]), np.array([0, 2]), "A"),
    # V2 (A): ∅ (all 0.25 < 0.3) — an empty set, a miss
    (np.array([[0.25, 0.25, 0.25, 0.25, 0.0, 0.0]]), np.array([3]), "A"),
    # V3 (B): {4} ∋ 4 ; {5} ∋ 5 — completed autonomously and correctly
    (np.array([[0.0, 0.0, 0.0, 0.0, 0.9, 0.1], [0.0, 0.0, 0.0, 0.0, 0.0, 1.0]]), np.array([4, 5]), "B"),
    # V4 (B): {0, 1} ∋ 1
    (np.array([[0.6, 0.35, 0.05, *Z]]), np.array([1]), "B"),
    # V5 (B): {0} ∌ 2 — a wrong singleton
    (np.array([[0.9, 0.05, 0.05, *Z]]), np.array([2]), "B"),
]
PROBS = [v[0] for v in VAL]
ACTS = [v[1] for v in VAL]
FAMS = [v[2] for v in VAL]


def test_overall_metrics():
    m = evaluate_sets(PROBS, ACTS, 0.3)
    assert m["n_scenarios"] == 5 and m["n_steps"] == 7
    assert m["set_size"] == pytest.approx(8 / 7)  # sizes 1,2,0,1,1,2,1
    assert m["help_rate"] == pytest.approx(2 / 7)
    assert m["coverage"] == pytest.approx(3 / 5)  # V1, V3, V4
    assert m["verification_rate"] == pytest.approx(2 / 5)  # V3, V5 (all singletons, V5 wrong)
    assert m["autonomous_success_rate"] == pytest.approx(1 / 5)  # V3
    assert m["top1_step_accuracy"] == pytest.approx(3 / 7)
    assert m["top1_scenario_accuracy"] == pytest.approx(1 / 5)
    assert m["empty_step_rate"] == pytest.approx(1 / 7)
    assert m["empty_scenario_rate"] == pytest.approx(1 / 5)
    assert m["delta"] == 0.3
    assert "per_family" not in m


def test_per_family_metrics():
    m = evaluate_sets(PROBS, ACTS, 0.3, families=FAMS)
    a, b = m["per_family"]["A"], m["per_family"]["B"]
    assert (a["n_scenarios"], a["n_steps"], b["n_scenarios"], b["n_steps"]) == (2, 3, 3, 4)
    assert a["set_size"] == pytest.approx(1.0) and b["set_size"] == pytest.approx(5 / 4)
    assert a["help_rate"] == pytest.approx(1 / 3) and b["help_rate"] == pytest.approx(1 / 4)
    assert a["coverage"] == pytest.approx(1 / 2) and b["coverage"] == pytest.approx(2 / 3)
    assert a["verification_rate"] == 0.0 and b["verification_rate"] == pytest.approx(2 / 3)
    assert a["autonomous_success_rate"] == 0.0 and b["autonomous_success_rate"] == pytest.approx(1 / 3)
    assert a["empty_scenario_rate"] == pytest.approx(1 / 2) and b["empty_step_rate"] == 0.0
    # overall figures are unchanged by asking for families
    assert m["coverage"] == pytest.approx(3 / 5)


def test_extreme_thresholds():
    full = evaluate_sets(PROBS, ACTS, 0.0)
    assert full["set_size"] == 6.0 and full["help_rate"] == 1.0 and full["coverage"] == 1.0
    assert full["verification_rate"] == 0.0
    none = evaluate_sets(PROBS, ACTS, 1.01)
    assert none["set_size"] == 0.0 and none["coverage"] == 0.0 and none["empty_step_rate"] == 1.0


def test_bad_inputs():
    with pytest.raises(CofineError):
        evaluate_sets([], [], 0.3)
    with pytest.raises(CofineError):
        evaluate_sets(PROBS, ACTS, 0.3, families=["A"])


def test_sweep_matches_separate_calibrate_and_evaluate():
    alphas = [0.2, 0.4, 0.6, 0.05]
    rows = sweep_alphas(PROBS, ACTS, PROBS, ACTS, alphas, families=FAMS)
    assert [r["alpha"] for r in rows] == alphas
    for r, alpha in zip(rows, alphas, strict=True):
        cal = calibrate(PROBS, ACTS, alpha) if alpha != 0.05 else None
        if cal is not None:
            assert r["delta"] == cal.delta and r["k"] == cal.k
            assert r["coverage"] == evaluate_sets(PROBS, ACTS, cal.delta)["coverage"]
        assert r["coverage_target"] == pytest.approx(1 - alpha)
        assert set(r["per_family"]) == {"A", "B"}
    assert rows[-1]["full_sets"] and rows[-1]["set_size"] == 6.0  # D=5 is too small for 0.95


def test_sweep_coverage_monotone_in_alpha():
    rng = np.random.default_rng(3)
    probs = [rng.dirichlet(np.ones(6), size=3) for _ in range(200)]
    acts = [rng.integers(0, 6, size=3) for _ in range(200)]
    rows = sweep_alphas(probs[:100], acts[:100], probs[100:], acts[100:], np.linspace(0.02, 0.5, 25))
    sizes = [r["set_size"] for r in rows]
    covs = [r["coverage"] for r in rows]
    assert all(x >= y for x, y in zip(sizes, sizes[1:], strict=False))
    assert all(x >= y for x, y in zip(covs, covs[1:], strict=False))


def test_format_table_layout():
    rows = sweep_alphas(PROBS, ACTS, PROBS, ACTS, [0.4], families=None)
    text = text_table(rows)
    header, rule, line = text.splitlines()
    for col in ("1−α", "Set Size ↓", "Help Rate ↓", "Coverage", "Verification Rate ↑", "Top-1", "Empty"):
        assert col in header
    assert set(rule.replace(" ", "")) == {"-"}
    r = rows[0]
    assert line.split()[0] == "0.6"
    assert f"{r['set_size']:.3f}" in line and f"{100 * r['coverage']:.1f}%" in line
    labelled = text_table([{**r, "method": "UA"}], label_key="method")
    assert "Method" in labelled.splitlines()[0] and "UA" in labelled.splitlines()[2]


def test_per_action_top1_on_the_hand_table():
    # argmax per step: V1 0, 1 | V2 0 (tie: the first) | V3 4, 5 | V4 0 | V5 0; expert 0, 2 | 3 | 4, 5 | 1 | 2
    rows = per_action_top1(PROBS, ACTS)
    assert [r["expert_steps"] for r in rows] == [1, 1, 2, 1, 1, 1]
    assert [r["ranked_first"] for r in rows] == [4, 1, 0, 0, 1, 1]
    assert [r["top1_recall"] for r in rows] == [1.0, 0.0, 0.0, 0.0, 1.0, 1.0]
    assert rows[3]["name"] == "pick up object"
    prior = per_action_top1([np.tile([0.1, 0.1, 0.5, 0.1, 0.1, 0.1], (3, 1))], [np.array([2, 2, 3])])
    assert prior[2]["top1_recall"] == 1.0 and prior[3]["top1_recall"] == 0.0 and prior[0]["top1_recall"] is None
    with pytest.raises(CofineError, match="do not fit"):
        per_action_top1([np.zeros((2, 6))], [np.array([0])])
