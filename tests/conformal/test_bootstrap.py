"""Paired bootstrap CI of B − A (cofine.conformal.bootstrap) on hand-made scores."""

import numpy as np
import pytest

from cofine.conformal import calibrate, evaluate_sets
from cofine.conformal.bootstrap import ModelScores, paired_difference_ci
from cofine.errors import CofineError


def _scores(rng, actions, sharp):
    out = []
    for a in actions:
        logits = rng.normal(size=(len(a), 6))
        logits[np.arange(len(a)), a] += sharp
        out.append(np.exp(logits) / np.exp(logits).sum(axis=1, keepdims=True))
    return out


@pytest.fixture(scope="module")
def data():
    rng = np.random.default_rng(0)
    cal = [rng.integers(0, 6, size=rng.integers(1, 5)) for _ in range(60)]
    val = [rng.integers(0, 6, size=rng.integers(1, 5)) for _ in range(60)]
    weak = [ModelScores(_scores(rng, cal, 1.0), _scores(rng, val, 1.0)) for _ in range(2)]
    strong = [ModelScores(_scores(rng, cal, 4.0), _scores(rng, val, 4.0)) for _ in range(2)]
    return cal, val, weak, strong


def test_identical_methods_give_zero_and_a_zero_width_interval(data):
    cal, val, weak, _ = data
    ci = paired_difference_ci(weak, weak, cal, val, 0.1, n_boot=50)
    for m in ("set_size", "help_rate", "verification_rate", "coverage"):
        assert ci[m].diff == 0 and ci[m].lo == 0 and ci[m].hi == 0 and not ci[m].excludes_zero()


def test_a_sharper_method_has_smaller_sets_with_an_interval_below_zero(data):
    cal, val, weak, strong = data
    ci = paired_difference_ci(weak, strong, cal, val, 0.1, n_boot=200, seed=1)
    assert ci["set_size"].hi < 0 and ci["set_size"].excludes_zero()
    assert ci["set_size"].lo <= ci["set_size"].diff <= ci["set_size"].hi
    assert ci["verification_rate"].lo > 0


def test_point_estimate_is_the_difference_of_the_seed_means(data):
    cal, val, weak, strong = data

    def mean_size(models):
        return np.mean([evaluate_sets(m.val, val, calibrate(m.cal, cal, 0.1).delta)["set_size"] for m in models])

    ci = paired_difference_ci(weak, strong, cal, val, 0.1, metrics=["set_size"], n_boot=10)
    assert ci["set_size"].diff == pytest.approx(mean_size(strong) - mean_size(weak))


def test_unpaired_seed_counts_and_unknown_metrics_are_refused(data):
    cal, val, weak, strong = data
    with pytest.raises(CofineError, match="same number"):
        paired_difference_ci(weak, strong[:1], cal, val, 0.1)
    with pytest.raises(CofineError, match="unknown metrics"):
        paired_difference_ci(weak, strong, cal, val, 0.1, metrics=["accuracy"])


def test_resampling_one_source_alone_gives_a_narrower_interval_and_nothing_gives_the_point(data):
    cal, val, weak, strong = data
    full = paired_difference_ci(weak, strong, cal, val, 0.1, n_boot=200, seed=1)["set_size"]
    none = paired_difference_ci(weak, strong, cal, val, 0.1, n_boot=20, seed=1, resample=())["set_size"]
    assert none.lo == none.hi == none.diff == full.diff  # nothing drawn: every replicate is the data as drawn
    for src in ("seeds", "cal", "val"):
        one = paired_difference_ci(weak, strong, cal, val, 0.1, n_boot=200, seed=1, resample=(src,))["set_size"]
        assert one.diff == full.diff and one.hi - one.lo <= full.hi - full.lo
    with pytest.raises(CofineError, match="resample.*seeds, cal, val"):
        paired_difference_ci(weak, strong, cal, val, 0.1, n_boot=5, resample=("scenarios",))


def test_b_on_other_steps_of_the_same_scenarios_is_measured_on_its_own_steps(data):
    """B scored on another plan of each scenario (other lengths and actions): its side of the difference is
    its own calibration and metrics on its own steps, and other scenario counts are refused."""
    cal, val, weak, _ = data
    rng = np.random.default_rng(7)
    cal_b = [rng.integers(0, 6, size=rng.integers(1, 7)) for _ in cal]
    val_b = [rng.integers(0, 6, size=rng.integers(1, 7)) for _ in val]
    other = [ModelScores(_scores(rng, cal_b, 4.0), _scores(rng, val_b, 4.0)) for _ in range(2)]

    def mean(models, c, v, metric):
        return np.mean([evaluate_sets(m.val, v, calibrate(m.cal, c, 0.1).delta)[metric] for m in models])

    ci = paired_difference_ci(weak, other, cal, val, 0.1, n_boot=50, cal_actions_b=cal_b, val_actions_b=val_b)
    for metric in ("set_size", "help_rate", "coverage"):
        assert ci[metric].diff == pytest.approx(mean(other, cal_b, val_b, metric) - mean(weak, cal, val, metric))
    assert ci["set_size"].excludes_zero() and ci["set_size"].diff < 0
    same = paired_difference_ci(weak, weak, cal, val, 0.1, n_boot=20, cal_actions_b=cal, val_actions_b=val)
    assert all(v.diff == 0 and v.lo == 0 and v.hi == 0 for v in same.values())
    with pytest.raises(CofineError, match="same scenarios for both methods: 60 and 59 calibration"):
        paired_difference_ci(weak, other, cal, val, 0.1, cal_actions_b=cal_b[:-1], val_actions_b=val_b)
