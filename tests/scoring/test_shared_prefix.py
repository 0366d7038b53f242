"""Shared-prefix passes (cofine.scoring.shared): the same scores as running every prompt in full."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from cofine.scoring import Scorer, encode_prompts
from cofine.scoring import shared as shared_mod
from cofine.scoring.prefix import PrefixCache, bottom_hidden, prefix_setup
from cofine.scoring.shared import MIN_SHARED, common_prefix, prefix_batches


@pytest.fixture(scope="module")
def scenario_prompts():
    """The steps of a few BabyAI scenarios in two styles: focus (~190 tokens) and paper (~570, beyond the
    tiny model's sliding window of 64)."""
    from cofine.envs import generate_dataset
    from cofine.prompts import scenario_prompts as steps

    records, _ = generate_dataset("babyai", "val", 3, seed=0, workers=1, progress=False)
    return {style: [p for r in records for p in steps(r, style)] for style in ("focus", "paper")}


def _count_shared(monkeypatch) -> list[int]:
    """Record the prefix length of every shared pass that runs."""
    seen: list[int] = []
    real = shared_mod.shared_pass

    def spy(model, prefix, *args, **kwargs):
        seen.append(prefix.shape[1])
        return real(model, prefix, *args, **kwargs)

    monkeypatch.setattr(shared_mod, "shared_pass", spy)
    return seen


def test_common_prefix_leaves_every_row_a_token_of_its_own():
    assert common_prefix([[1, 2, 3, 4], [1, 2, 3, 5], [1, 2, 9]]) == 2
    assert common_prefix([[1, 2, 3], [1, 2, 3, 4]]) == 2  # the shorter row keeps its last token
    assert common_prefix([[1, 2, 3]]) == 2
    assert common_prefix([[7, 1], [8, 1]]) == 0
    assert common_prefix([]) == 0


def test_prefix_batches_cover_each_prompt_once_within_budget_in_any_input_order(tokenizer, scenario_prompts):
    seqs = encode_prompts(tokenizer, scenario_prompts["focus"], " ")
    batches = prefix_batches(seqs, 16, 600)
    assert sorted(i for b in batches for i in b) == list(range(len(seqs)))
    for b in batches:
        group = [seqs[i] for i in b]
        p = common_prefix(group)
        assert len(b) <= 16
        assert len(b) == 1 or len(b) * (max(map(len, group)) - p) + p <= 600
    assert any(common_prefix([seqs[i] for i in b]) >= 50 for b in batches if len(b) > 1)
    perm = np.random.default_rng(0).permutation(len(seqs))
    again = prefix_batches([seqs[i] for i in perm], 16, 600)
    assert [[int(perm[i]) for i in b] for b in again] == batches


@pytest.mark.parametrize("style", ["focus", "paper"])
def test_shared_prefix_scores_equal_the_plain_scores_fp32(tiny, scenario_prompts, style, monkeypatch):
    prompts = scenario_prompts[style]
    plain = Scorer(tiny, progress=False).score_prompts(prompts)
    seen = _count_shared(monkeypatch)
    got = Scorer(tiny, progress=False, share_prefix=True).score_prompts(prompts)
    assert seen and min(seen) >= MIN_SHARED  # the shared path ran, not the plain one
    np.testing.assert_allclose(got, plain, atol=1e-5)
    np.testing.assert_allclose(got.sum(axis=1), 1.0, atol=1e-5)


def test_shared_prefix_in_bf16_stays_within_bf16_rounding_of_the_plain_scores(scenario_prompts, monkeypatch):
    """The CPU recipe turns shared prefixes on, and on a CPU with native bf16 the model runs in bf16."""
    from cofine.scoring import load_model

    bf16 = load_model("tiny:0", device="cpu", dtype="bf16")
    prompts = scenario_prompts["focus"][:12]
    plain = Scorer(bf16, progress=False).score_prompts(prompts)
    seen = _count_shared(monkeypatch)
    got = Scorer(bf16, progress=False, share_prefix=True).score_prompts(prompts)
    assert seen and got.dtype == plain.dtype and np.isfinite(got).all()
    np.testing.assert_allclose(got, plain, atol=2e-2)  # bf16 keeps 8 bits of mantissa
    np.testing.assert_allclose(got.sum(axis=1), 1.0, atol=1e-3)


def test_rows_of_different_option_counts_share_a_prefix_too(tiny, scenario_prompts, monkeypatch):
    prompts = scenario_prompts["focus"][:12]
    ks = [3 + i % 4 for i in range(len(prompts))]
    plain = Scorer(tiny, progress=False).score_prompts(prompts, num_options=ks)
    seen = _count_shared(monkeypatch)
    got = Scorer(tiny, progress=False, share_prefix=True).score_prompts(prompts, num_options=ks)
    assert seen
    np.testing.assert_allclose(got, plain, atol=1e-5)  # NaN where plain has NaN too
    assert np.isnan(got[0, 3:]).all() and not np.isnan(got[0, :3]).any()


def test_shared_bottom_rows_equal_each_prompt_run_alone(tiny, scenario_prompts):
    seqs = encode_prompts(tiny.tokenizer, scenario_prompts["focus"][:6], " ")
    p = common_prefix(seqs)
    assert p >= MIN_SHARED
    rows = shared_mod.shared_bottom_rows(tiny.model, seqs, p, 1, 0, torch.device("cpu"))
    with torch.no_grad():
        for s, row in zip(seqs, rows, strict=True):
            alone = bottom_hidden(tiny.model, torch.tensor([s]), torch.ones(1, len(s), dtype=torch.long), 1)[0]
            assert row.shape == alone.shape
            torch.testing.assert_close(row, alone, rtol=1e-5, atol=1e-5)


def test_shared_prefix_over_cached_hidden_states_equals_the_plain_pass(tiny, scenario_prompts, tmp_path, monkeypatch):
    prompts = scenario_prompts["paper"]
    plain = Scorer(tiny, progress=False).score_prompts(prompts)
    seen = _count_shared(monkeypatch)
    sc = Scorer(tiny, progress=False, prefix_split=1, prefix_dir=str(tmp_path), share_prefix=True)
    got = sc.score_prompts(prompts)
    assert len(seen) >= 2  # bottom rows and top layers both shared
    np.testing.assert_allclose(got, plain, atol=1e-5)
    # read back from disk under the shared-prefix key, equal to what was computed
    again = Scorer(tiny, progress=False, prefix_split=1, prefix_dir=str(tmp_path), share_prefix=True)
    assert len(again.prefix) == len(prompts)
    np.testing.assert_array_equal(again.score_prompts(prompts), got)
    # the plain mode does not see those rows
    assert len(Scorer(tiny, progress=False, prefix_split=1, prefix_dir=str(tmp_path)).prefix) == 0


def test_shared_prefix_has_its_own_cache_keys(tiny):
    assert Scorer(tiny, progress=False, share_prefix=True).setup_key() != Scorer(tiny, progress=False).setup_key()
    assert prefix_setup("m", "fp32", 1, " ", 64, True) != prefix_setup("m", "fp32", 1, " ", 64)
    with pytest.raises(ValueError, match="share_prefix"):
        Scorer(tiny, progress=False, prefix_split=1, prefix_cache=PrefixCache("x"), share_prefix=True)
