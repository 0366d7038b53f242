"""Dataset generation: determinism, disjoint split seeds, family balance, rejections by reason."""

from __future__ import annotations

import pytest

from cofine.envs import FAMILIES, generate_dataset
from cofine.envs import expert as expert_mod
from cofine.envs.dataset import SEED_STRIDE, read_dataset, seed_base
from cofine.errors import CofineError
from cofine.io import write_jsonl


def test_same_arguments_same_bytes_for_any_worker_count(tmp_path):
    a, _ = generate_dataset("babyai", "cal", 10, seed=3, workers=2, progress=False)
    b, _ = generate_dataset("babyai", "cal", 10, seed=3, workers=1, progress=False)
    write_jsonl(tmp_path / "a.jsonl", a)
    write_jsonl(tmp_path / "b.jsonl", b)
    assert (tmp_path / "a.jsonl").read_bytes() == (tmp_path / "b.jsonl").read_bytes()
    c, _ = generate_dataset("babyai", "cal", 10, seed=4, workers=1, progress=False)
    assert [r["seed"] for r in c] != [r["seed"] for r in a]
    assert read_dataset(tmp_path / "a.jsonl") == a


def test_splits_and_distributions_never_share_seeds():
    ranges = []
    for seed in (0, 1, 2):
        for dist in ("babyai", "minicity"):
            for split in ("train", "cal", "val"):
                base = seed_base(dist, split, seed)
                ranges.append((base, base + 100_000 * SEED_STRIDE))
    ranges.sort()
    assert all(hi <= lo2 for (_, hi), (lo2, _) in zip(ranges, ranges[1:], strict=False))
    train, _ = generate_dataset("babyai", "train", 8, workers=1, progress=False)
    val, _ = generate_dataset("babyai", "val", 8, workers=1, progress=False)
    assert not {r["seed"] for r in train} & {r["seed"] for r in val}


@pytest.mark.parametrize("n, families", [(9, None), (7, ["PickUp", "PutNext"]), (3, ["GoTo"])])
def test_family_balance(n, families):
    records, stats = generate_dataset("minicity", "val", n, families=families, workers=1, progress=False)
    counts = list(stats["families"].values())
    assert len(records) == n and max(counts) - min(counts) <= 1
    assert set(stats["families"]) == set(families or FAMILIES)


def test_horizon_cap_rejections_are_counted_and_skipped():
    records, stats = generate_dataset(
        "babyai", "val", 8, families=["PutNext"], horizon_cap=6, workers=1, progress=False
    )
    assert all(r["horizon"] <= 6 for r in records)
    assert stats["rejections"].get("horizon_cap", 0) > 0
    assert stats["attempts"] == 8 + sum(stats["rejections"].values())
    # a rejected slot moves on to its next candidate seed, deterministically
    assert any((r["seed"] - seed_base("babyai", "val")) % SEED_STRIDE > 0 for r in records)


def test_bot_exceptions_are_counted_not_raised(monkeypatch):
    calls = {"n": 0}
    original = expert_mod.FullyObservedBot.replan

    def flaky(self, action_taken=None):
        calls["n"] += 1
        if calls["n"] % 7 == 0:
            raise AssertionError("Forward cell is empty")
        return original(self, action_taken)

    monkeypatch.setattr(expert_mod.FullyObservedBot, "replan", flaky)
    records, stats = generate_dataset("babyai", "train", 12, workers=1, progress=False)
    assert len(records) == 12
    assert stats["rejections"]["bot_error:AssertionError"] > 0


def test_bad_arguments():
    for kwargs, match in [
        ({"distribution": "atari"}, "unknown distribution 'atari'"),
        ({"n": 0}, "positive integer"),
        ({"n": -5}, "positive integer"),
        ({"families": ["GoTo", "Fly"]}, "unknown mission family 'Fly'"),
        ({"families": []}, "the family list is empty; name at least one of GoTo,PickUp"),
        ({"split": "test"}, "unknown split 'test'"),
        ({"seed": -1}, "non-negative"),
    ]:
        args = {"distribution": "babyai", "split": "val", "n": 4, **kwargs}
        with pytest.raises(CofineError, match=match):
            generate_dataset(progress=False, **args)
