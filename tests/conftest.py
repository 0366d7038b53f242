"""Shared pytest fixtures: the real Gemma 3 tokenizer and the tiny random-weight model (session-scoped).

The embedded GGUF is in the HF-format cache before the first test (scripts/setup.sh converts it; a
session that finds the cache empty converts it first, ≈50 s); the tokenizer then loads in a couple of seconds. The real 270M model is only loaded by ``@pytest.mark.model``
tests through the ``embedded`` fixture.
"""

from __future__ import annotations

import os
import signal

# idle OpenMP threads must sleep, not spin: on a shared CPU spinning threads slow torch 4-70x
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

import numpy as np  # noqa: E402
import pytest  # noqa: E402
import torch  # noqa: E402

# CPU time is shared: keep tests to the default thread count but never oversubscribe
torch.set_num_threads(min(torch.get_num_threads(), 2))

# A suite started in the background (``pytest &`` in a script) inherits SIGINT ignored, and so would every
# `cofine` child a test starts: the Ctrl-C tests would then time out although cofine is right to respect
# an ignored SIGINT. The tests play a foreground terminal, so their children start with the default.
if signal.getsignal(signal.SIGINT) is signal.SIG_IGN:
    signal.signal(signal.SIGINT, signal.default_int_handler)


@pytest.fixture(scope="session", autouse=True)
def _embedded_model_prepared():
    """The embedded model converted into the cache before any test runs (scripts/setup.sh does it too).

    Without it, the first test to touch the tokenizer (in process or in a `cofine` child) would do the
    conversion and see its announcement on stderr, so an outcome would depend on the cache and the order.
    """
    from cofine.scoring.gguf import embedded_dir

    embedded_dir()


@pytest.fixture(scope="session")
def tokenizer():
    """The real Gemma 3 tokenizer of the embedded model (from the cofine model cache)."""
    from cofine.scoring import embedded_tokenizer

    return embedded_tokenizer()


@pytest.fixture(scope="session")
def tiny(tokenizer):
    """LoadedModel of the tiny Gemma 3 (seed 0, fp32 weights, CPU) with the real tokenizer."""
    from cofine.scoring import load_model

    return load_model("tiny:0", device="cpu", dtype="fp32")


@pytest.fixture(scope="session")
def embedded():
    """LoadedModel of the real embedded Gemma 3 270M (only for @pytest.mark.model tests)."""
    from cofine.scoring import load_model

    return load_model(device="cpu")


FAMILIES = ("GoTo", "PickUp", "PickUpThenGoTo", "PutNext")


def _make_scores(path, n, seed=0, model="tiny:0", adapter=None, sharp=3.0):
    """A synthetic scores file: n scenarios, horizons 1..6, the true action favoured by ``sharp``."""
    rng = np.random.default_rng(seed)
    recs = []
    for i in range(n):
        h = int(rng.integers(1, 7))
        acts = rng.integers(0, 6, size=h)
        logits = rng.normal(size=(h, 6))
        logits[np.arange(h), acts] += sharp
        p = np.exp(logits) / np.exp(logits).sum(axis=1, keepdims=True)
        recs.append(
            {"id": f"s{i:04d}", "family": FAMILIES[i % 4], "actions": acts.tolist(), "probs": p.tolist()}
        )
    header = {"model": model, "adapter": adapter, "prompt_style": "paper", "dataset": "d.jsonl"}
    from cofine.scores_file import write_scores

    write_scores(path, header, recs, overwrite=True)
    return path



@pytest.fixture
def make_scores():
    """Factory for synthetic scores files (see ``_make_scores``)."""
    return _make_scores


def _mixed_k_episodes(n, seed, groups=("g",)):
    """n episodes whose steps offer K = 2, 4, 6 and 17 options (17: letters), groups taken in turn."""
    import random

    from cofine.episodes import Episode, Step
    from cofine.prompts import mcq_prompt

    rng = random.Random(seed)
    eps = []
    for i in range(n):
        steps = []
        for k in (2, 4, 6, 17):
            options = [f"item {j}" for j in rng.sample(range(40), k)]
            prompt = mcq_prompt(f"Episode {i}: which item comes first?", options)
            steps.append(Step(prompt, tuple(options), rng.randrange(k)))
        eps.append(Episode(f"e{seed}-{i:02d}", groups[i % len(groups)], tuple(steps)))
    return eps


@pytest.fixture
def mixed_k_episodes():
    """Factory of episodes with K = 2, 4, 6, 17 in every episode (see ``_mixed_k_episodes``)."""
    return _mixed_k_episodes
