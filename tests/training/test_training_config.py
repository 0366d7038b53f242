"""TrainConfig loading/validation, the curriculum schedule and pools, and step-pair sampling (no model)."""

import numpy as np
import pytest
import torch

from cofine.config import diff_keys
from cofine.errors import CofineError
from cofine.training import FAMILIES, load_train_config
from cofine.training.config import VOLATILE_KEYS, CurriculumSection
from cofine.training.curriculum import build_pools, make_phases, phase_at, unscheduled_families
from cofine.training.data import StepPairs, check_records, collate, epoch_batches, steps_in_epoch


def test_families_are_the_dataset_contract():
    from cofine.envs import FAMILIES as ENV_FAMILIES
    from cofine.training import config, curriculum

    assert FAMILIES is ENV_FAMILIES and config.FAMILIES is ENV_FAMILIES and curriculum.FAMILIES is ENV_FAMILIES


def test_defaults_are_appendix_b(tmp_path):
    cfg = load_train_config("configs/train/default.yaml")
    assert (cfg.lora.r, cfg.lora.alpha, cfg.optim.lr, cfg.optim.batch_size) == (16, 128, 5e-5, 4)
    assert (cfg.conformal.K, cfg.conformal.alpha, cfg.method.psi) == (10, 0.05, "hard")
    assert cfg.curriculum.start_epochs == [1, 6, 11, 21] and cfg.curriculum.retain == [100, 100, 500, 1000]
    assert cfg.method.lam == pytest.approx(0.1)  # resolved default for cofine


def test_lambda_alias_float_strings_and_curriculum_off(tmp_path):
    p = tmp_path / "c.yaml"
    p.write_text("method:\n  name: ui\n  lambda: 0.3\noptim:\n  lr: 1e-4\ncurriculum: off\n")
    cfg = load_train_config(p)
    assert cfg.method.lam == pytest.approx(0.3) and cfg.optim.lr == pytest.approx(1e-4)
    assert cfg.curriculum.enabled is False
    cfg = load_train_config(None, ["method.lambda=0.5", "optim.lr=2e-5", "curriculum=null"])
    assert cfg.method.lam == pytest.approx(0.5) and cfg.optim.lr == pytest.approx(2e-5)
    assert not cfg.curriculum.enabled
    assert load_train_config(None, ["method.name=ua"]).method.lam == 0.0


@pytest.mark.parametrize(
    "overrides, match",
    [
        (["method.lam=-0.1"], "lambda must be >= 0"),
        (["method.name=ua", "method.lam=0.2"], "λ = 0 baseline"),
        (["conformal.K=0"], "conformal.K"),
        (["conformal.K=-3"], "conformal.K"),
        (["conformal.alpha=1.5"], "alpha"),
        (["method.name=sgd"], "method.name"),
        (["curriculum.families=[GoTo, '', PickUpThenGoTo, PutNext]"], "non-empty names"),
        (["curriculum.start_epochs=[1, 6, 6, 21]"], "strictly increasing"),
        (["curriculum.start_epochs=[2, 6, 11, 21]"], "begin at epoch 1"),
        (["curriculum.retain=[100, 100]"], "one entry per phase"),
        (["optim.steps_per_epoch=0"], "steps_per_epoch"),
        (["optim.bogus=1"], "unknown config key 'optim.bogus'"),
        (["model.dtype=fp16"], "model.dtype"),
    ],
)
def test_bad_config_values(overrides, match):
    with pytest.raises(CofineError, match=match):
        load_train_config(None, overrides)


def test_diff_keys_ignores_progress():
    a = {"optim": {"lr": 1e-4, "seed": 0}, "progress": True}
    b = {"optim": {"lr": 2e-4, "seed": 0}, "progress": False}
    assert diff_keys(a, b, ignore=VOLATILE_KEYS, missing_is_none=True) == ["optim.lr"]
    # what --resume compares: a key an older run did not save equals the new key's null default
    saved = {"lora": {"r": 16}, "model": {"device": "cpu"}}
    now = {"lora": {"r": 16, "top_layers": None}, "model": {"device": "cuda"}}
    assert diff_keys(saved, now, ignore=VOLATILE_KEYS, missing_is_none=True) == []
    assert diff_keys(saved, {**now, "lora": {"r": 8}}, ignore=VOLATILE_KEYS, missing_is_none=True) == ["lora.r"]


def test_phases_and_pools():
    cur = CurriculumSection(start_epochs=[1, 3, 5], families=["GoTo", "PickUp", "PutNext"], retain=[100, 2, 3])
    phases = make_phases(cur)
    assert [phase_at(phases, e).family for e in range(1, 8)] == ["GoTo"] * 2 + ["PickUp"] * 2 + ["PutNext"] * 3
    fams = ["GoTo"] * 5 + ["PickUp"] * 4 + ["PutNext"] * 3 + ["PickUpThenGoTo"] * 2
    pools = build_pools(phases, fams, seed=0)
    assert pools[0].tolist() == [0, 1, 2, 3, 4]  # retain[0] has nothing before it
    assert set(range(5, 9)) <= set(pools[1].tolist()) and len(pools[1]) == 4 + 2
    assert all(i < 5 for i in set(pools[1].tolist()) - set(range(5, 9)))  # retained from GoTo only
    assert len(pools[2]) == 3 + 3 and all(i < 9 for i in set(pools[2].tolist()) - {9, 10, 11})
    assert [p.tolist() for p in build_pools(phases, fams, seed=0)] == [p.tolist() for p in pools]  # fixed subsets
    assert unscheduled_families(phases, fams) == ["PickUpThenGoTo"]
    off = make_phases(CurriculumSection(enabled=False))
    assert build_pools(off, fams, seed=0)[0].tolist() == list(range(len(fams)))


def test_phase_without_data_is_an_error():
    phases = make_phases(CurriculumSection())
    with pytest.raises(CofineError, match="phase 3 \\(family PickUpThenGoTo.*no training data in train.jsonl"):
        build_pools(phases, ["GoTo", "PickUp", "PutNext"], seed=0, source="train.jsonl")


def test_check_records_rejects_actions_outside_options():
    good = {"id": "s0", "actions": [0, 5, 2]}
    check_records([good], "x.jsonl")
    for bad in (6, -1, 2.0, True, "1"):
        with pytest.raises(CofineError, match="x.jsonl: scenario s1 has action .* at step 1, outside the six options"):
            check_records([good, {"id": "s1", "actions": [0, bad]}], "x.jsonl")
    with pytest.raises(CofineError, match="holds no scenarios"):
        check_records([], "x.jsonl")


def test_epoch_batches_are_seeded_and_without_replacement():
    pool = np.arange(10, 20)
    a = epoch_batches(pool, 2, 4, seed=1, epoch=3)
    assert a.shape == (2, 4) and len(set(a.ravel().tolist())) == 8 and set(a.ravel().tolist()) <= set(pool.tolist())
    assert np.array_equal(a, epoch_batches(pool, 2, 4, seed=1, epoch=3))
    assert not np.array_equal(a, epoch_batches(pool, 2, 4, seed=1, epoch=4))
    long = epoch_batches(pool, 5, 4, seed=1, epoch=3)  # 20 draws = two full passes
    assert sorted(long.ravel().tolist()) == sorted(pool.tolist() * 2)
    assert steps_in_epoch(10, 4, None) == 2 and steps_in_epoch(3, 4, None) == 1 and steps_in_epoch(10, 4, 7) == 7


def test_balanced_batches_draw_every_action_of_the_pool_alike_and_are_seeded():
    targets = np.array([2] * 80 + [3] * 10 + [0] * 10)  # "go forward" 80 %, "pick up" and "turn left" 10 %
    pool = np.arange(5, 100)  # a phase's pool: a subset of the pairs
    a = epoch_batches(pool, 750, 8, seed=1, epoch=2, targets=targets)
    assert a.shape == (750, 8) and set(a.ravel().tolist()) <= set(pool.tolist())
    share = np.bincount(targets[a.ravel()], minlength=4)[[0, 2, 3]] / a.size
    assert np.all(np.abs(share - 1 / 3) < 0.02), share  # 6,000 draws: each class ~1/3 (s.e. 0.006)
    assert np.array_equal(a, epoch_batches(pool, 750, 8, seed=1, epoch=2, targets=targets))
    assert not np.array_equal(a, epoch_batches(pool, 750, 8, seed=1, epoch=3, targets=targets))


@pytest.mark.parametrize("bad", ["optim.sampling=weighted", "optim.sampling=Balanced"])
def test_unknown_sampling_is_refused(bad):
    with pytest.raises(CofineError, match="optim.sampling must be one of uniform, balanced"):
        load_train_config(None, ["model.name=tiny", bad])


def test_collate_right_pads():
    pairs = StepPairs([[5, 6, 7], [8]], np.array([3, 1]), ["GoTo", "GoTo"], np.array([0, 0]), np.array([0, 1]))
    ids, mask, y = collate(pairs, np.array([1, 0]), pad_id=0)
    assert ids.tolist() == [[8, 0, 0], [5, 6, 7]] and mask.tolist() == [[1, 0, 0], [1, 1, 1]]
    assert torch.equal(y, torch.tensor([1, 3]))
