"""option_logits, the batched Scorer and its cache on the tiny random-weight Gemma 3 (real tokenizer)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch

from cofine.errors import CofineError
from cofine.scoring import Scorer, build_tiny, encode_prompts, length_batches, option_logits, pad_batch

PROMPTS = [
    "Select an action by its corresponding number:\n0: turn left\n\nGoal of the agent: go to the red ball\n\n"
    "Your next action (choose number):\nAction:",
    "Goal: open the door.\nYour next action (choose number):\nAction:",
    "A much longer prompt. " * 12 + "\nYour next action (choose number):\nAction:",
    "Short. Action:",
    "Walls: 2 back, 2 forward. Objects: red key 1 forward 3 left.\nAction:",
]


def full_forward_option_logits(model, seqs, option_ids):
    """Reference: each prompt alone through the full model, logits at its last token, option columns."""
    rows = []
    with torch.no_grad():
        for s in seqs:
            ids = torch.tensor([s])
            logits = model(input_ids=ids, attention_mask=torch.ones_like(ids)).logits  # (1, T, V)
            rows.append(logits[0, -1, option_ids])
    return torch.stack(rows)  # (B, 6)


def test_option_logits_match_full_forward_with_padding(tiny):
    seqs = encode_prompts(tiny.tokenizer, PROMPTS, " ")
    assert len({len(s) for s in seqs}) == len(seqs), "prompts must have unequal lengths to exercise padding"
    ids, mask = pad_batch(seqs, pad_id=0)  # (B, T)
    with torch.no_grad():
        got = option_logits(tiny.model, ids, mask, tiny.option_ids)  # (B, 6)
    want = full_forward_option_logits(tiny.model, seqs, tiny.option_ids)
    assert got.shape == (len(PROMPTS), 6)
    torch.testing.assert_close(got, want, atol=1e-4, rtol=1e-4)
    assert want.std() > 0.1, "reference logits too flat for the comparison to mean anything"


def test_option_logits_without_padding_and_softcapping(tokenizer, tiny):
    capped = build_tiny(3, final_logit_softcapping=2.0)
    seqs = encode_prompts(tokenizer, PROMPTS[:1], " ")
    ids, mask = pad_batch(seqs)
    with torch.no_grad():
        got = option_logits(capped, ids, mask, tiny.option_ids)
    want = full_forward_option_logits(capped, seqs, tiny.option_ids)
    torch.testing.assert_close(got, want, atol=1e-5, rtol=1e-5)
    assert got.abs().max() <= 2.0  # soft-capping was applied


def test_option_logits_is_differentiable(tokenizer, tiny):
    model = build_tiny(1)
    ids, mask = pad_batch(encode_prompts(tokenizer, PROMPTS[:3], " "))
    logits = option_logits(model, ids, mask, tiny.option_ids)  # (3, 6)
    loss = torch.nn.functional.cross_entropy(logits, torch.tensor([0, 3, 5]))
    loss.backward()
    grad = model.model.layers[0].mlp.up_proj.weight.grad
    assert grad is not None and grad.abs().sum() > 0


def test_encode_prompts_appends_answer_prefix(tokenizer, tiny):
    (with_prefix,) = encode_prompts(tokenizer, ["Action:"], " ")
    (without,) = encode_prompts(tokenizer, ["Action:"], "")
    assert with_prefix[0] == tokenizer.bos_token_id
    assert with_prefix[:-1] == without and len(with_prefix) == len(without) + 1
    assert encode_prompts(tokenizer, [], " ") == []


def test_scorer_probs_sum_to_one_and_ignore_batching(tiny):
    prompts = PROMPTS * 3
    ref = Scorer(tiny, batch_size=1, progress=False).score_prompts(prompts)  # (15, 6)
    assert ref.shape == (15, 6) and ref.dtype == np.float32
    np.testing.assert_allclose(ref.sum(axis=1), 1.0, atol=1e-5)
    assert np.all(ref > 0)
    for bs, max_tok in ((4, None), (16, None), (16, 200)):
        got = Scorer(tiny, batch_size=bs, max_tokens_per_batch=max_tok, progress=False).score_prompts(prompts)
        np.testing.assert_allclose(got, ref, atol=2e-6)
    perm = np.random.default_rng(0).permutation(len(prompts))
    shuffled = Scorer(tiny, batch_size=4, progress=False).score_prompts([prompts[i] for i in perm])
    np.testing.assert_allclose(shuffled, ref[perm], atol=2e-6)
    assert np.abs(ref[0] - ref[1]).max() > 1e-3, "different prompts should get different scores"


def test_scorer_matches_full_forward_softmax(tiny):
    seqs = encode_prompts(tiny.tokenizer, PROMPTS, " ")
    want = torch.softmax(full_forward_option_logits(tiny.model, seqs, tiny.option_ids), -1).numpy()
    got = Scorer(tiny, batch_size=8, progress=False).score_prompts(PROMPTS)
    np.testing.assert_allclose(got, want, atol=1e-5)


def test_length_batches_cover_every_index_once_within_limits():
    lengths = [5, 50, 7, 300, 30, 31, 8, 9, 200]
    batches = length_batches(lengths, batch_size=3, max_tokens=100)
    flat = sorted(i for b in batches for i in b)
    assert flat == list(range(len(lengths)))
    for b in batches:
        assert len(b) <= 3
        assert len(b) == 1 or max(lengths[i] for i in b) * len(b) <= 100
    assert batches[0] == [3]  # longest first; over max_tokens alone
    with pytest.raises(CofineError, match="batch-size"):
        length_batches(lengths, batch_size=0)


def test_prompt_longer_than_context_names_scenario_and_fix(tiny):
    short = dataclasses.replace(tiny, max_length=20)
    record = {
        "id": "babyai-val-00007",
        "mission": "go to the red ball",
        "actions": [0],
        "family": "GoTo",
        "steps": [{"percepts": [["wall", -2, -1]], "carrying": None}],
    }
    with pytest.raises(CofineError, match=r"scenario babyai-val-00007 step 0 is \d+ tokens.*--style compact"):
        Scorer(short, progress=False).score_dataset([record], "paper")


def test_score_dataset_splits_per_scenario(tiny):
    rec = {
        "id": "a",
        "mission": "go to the red ball",
        "family": "GoTo",
        "actions": [2, 2, 1],
        "steps": [{"percepts": [["red ball", k, 0], ["wall", -1, 0]], "carrying": None} for k in (3, 2, 1)],
    }
    rec2 = {**rec, "id": "b", "actions": [0], "steps": rec["steps"][:1]}
    out = Scorer(tiny, progress=False).score_dataset([rec, rec2], "paper")
    assert [p.shape for p in out] == [(3, 6), (1, 6)]
    np.testing.assert_allclose(out[1][0], out[0][0], atol=2e-6)  # same first prompt
    assert np.abs(out[0][0] - out[0][1]).max() > 0


def test_cache_reuses_scores_without_running_the_model(tiny, tmp_path, monkeypatch):
    first = Scorer(tiny, progress=False, cache_dir=str(tmp_path)).score_prompts(PROMPTS)
    assert list(tmp_path.rglob("chunk-*.npz"))
    again = Scorer(tiny, progress=False, cache_dir=str(tmp_path))

    def boom(seqs):
        raise AssertionError("model ran despite a full cache")

    monkeypatch.setattr(again, "_run_batch", boom)
    np.testing.assert_array_equal(again.score_prompts(PROMPTS), first)
    other = dataclasses.replace(tiny, identity="tiny:99")  # another model: no hits
    assert len(Scorer(other, progress=False, cache_dir=str(tmp_path)).cache) == 0


def test_shards_split_batches_deterministically():
    from cofine.scoring import Shard

    batches = [[0, 1], [2], [3, 4], [5], [6]]
    parts = [Shard(r, 2).take(batches) for r in range(2)]
    assert parts == [[[0, 1], [3, 4], [6]], [[2], [5]]]
    assert Shard.single().take(batches) == batches and Shard.single().is_main and not Shard(1, 2).is_main


@pytest.mark.slow
def test_compiled_scorer_matches_eager(tokenizer, tiny):
    from cofine.scoring import load_model

    compiled = load_model("tiny:0", dtype="fp32")
    got = Scorer(compiled, progress=False, compile=True).score_prompts(PROMPTS)
    assert all(getattr(layer, "_cofine_compiled", False) for layer in compiled.model.model.layers)
    np.testing.assert_allclose(got, Scorer(tiny, progress=False).score_prompts(PROMPTS), atol=1e-5)


MIXED_K = [2, 4, 6, 17, 4]  # one batch of steps with different numbers of options, letters for 17


@pytest.mark.parametrize("prefix_split", [0, 1])
def test_scorer_scores_each_prompt_over_its_own_options(tiny, tmp_path, prefix_split):
    """Rows of K = 2, 4, 6, 17 in one batch: each row equals its prompt alone through the full model over
    its own labels (digits after " ", letters after the prompt), NaN after its K; the cache keeps K."""
    from cofine.labels import labels_for

    want = []
    for p, k in zip(PROMPTS, MIXED_K, strict=True):
        seq = encode_prompts(tiny.tokenizer, [p], tiny.prefix_for(k))
        want.append(torch.softmax(full_forward_option_logits(tiny.model, seq, tiny.ids_for(k))[0], -1).numpy())
    assert len(labels_for(17)) == 17 and labels_for(17)[-1] == "Q" and tiny.prefix_for(17) == ""
    cache = tmp_path / "cache"
    scorer = Scorer(tiny, batch_size=8, progress=False, cache_dir=str(cache), prefix_split=prefix_split,
                    prefix_dir=str(tmp_path / "prefix") if prefix_split else None)
    got = scorer.score_prompts(PROMPTS, num_options=MIXED_K)
    assert got.shape == (5, 17)
    for i, k in enumerate(MIXED_K):
        np.testing.assert_allclose(got[i, :k], want[i], atol=2e-5)
        assert np.isnan(got[i, k:]).all()
    again = Scorer(tiny, batch_size=2, progress=False, cache_dir=str(cache), prefix_split=prefix_split,
                   prefix_dir=str(tmp_path / "prefix") if prefix_split else None)
    np.testing.assert_array_equal(again.score_prompts(PROMPTS, num_options=MIXED_K), got)  # from the cache
    six = again.score_prompts(PROMPTS, num_options=6)  # the same text asked with six options is another key
    assert six.shape == (5, 6) and not np.isnan(six).any()


def test_score_episodes_gives_each_episode_its_own_width(tiny):
    from cofine.episodes import Episode, Step
    from cofine.labels import labels_for

    eps = [Episode("a", "g", tuple(Step(p, labels_for(k), 0) for p, k in zip(PROMPTS[:3], (2, 17, 4), strict=True))),
           Episode("b", "g", (Step(PROMPTS[3], labels_for(4), 3),))]
    tables = Scorer(tiny, progress=False).score_episodes(eps)
    assert [t.shape for t in tables] == [(3, 17), (1, 4)]
    assert np.isnan(tables[0][0, 2:]).all() and not np.isnan(tables[1]).any()
    np.testing.assert_allclose(np.nansum(tables[0], axis=1), 1.0, atol=1e-5)


def test_a_k_beyond_the_loaded_labels_is_one_clear_error(tiny):
    import dataclasses as dc

    digits_only = dc.replace(tiny, answers={"digits": tiny.answers["digits"]})
    with pytest.raises(CofineError, match="max_options=12 or more"):
        Scorer(digits_only, progress=False).score_prompts(PROMPTS[:1], num_options=12)
    with pytest.raises(CofineError, match="at least 2 options"):
        Scorer(tiny, progress=False).score_prompts(PROMPTS[:1], num_options=1)
