"""A tiny random-weight Gemma 3 text model with the real Gemma vocabulary, for tests and smoke runs.

It has the embedded model's architecture (sliding + full attention layers, tied embeddings, GQA) at
toy width, and the full 262,144-token vocabulary so the real Gemma 3 tokenizer drives it.
"""

from __future__ import annotations

import copy
from collections import OrderedDict

import torch

from cofine.errors import CofineError

TINY_DEFAULTS = dict(
    vocab_size=262144,
    hidden_size=64,
    intermediate_size=128,
    num_hidden_layers=2,
    num_attention_heads=2,
    num_key_value_heads=1,
    head_dim=32,
    query_pre_attn_scalar=32,
    max_position_embeddings=4096,
    sliding_window=64,
    layer_types=["sliding_attention", "full_attention"],
    pad_token_id=0,
    bos_token_id=2,
    eos_token_id=1,
    tie_word_embeddings=True,
    initializer_range=0.2,  # wider than the usual 0.02 so option probabilities are far from uniform
)


TINY = "tiny"


def is_tiny_model(name: str | None) -> bool:
    """Whether ``name`` (a --model value) names the tiny test model: "tiny" or "tiny:SEED".

    Only the name is looked at; :func:`parse_tiny` checks that SEED is an integer.
    """
    return name is not None and (name == TINY or name.startswith(TINY + ":"))


def parse_tiny(name: str) -> int:
    """``"tiny"`` → seed 0, ``"tiny:SEED"`` → SEED."""
    _, _, seed = name.partition(":")
    if not seed:
        return 0
    try:
        value = int(seed)
    except ValueError:
        raise CofineError(f"--model {name[:40]!r}: the tiny model takes an integer seed, e.g. tiny:0") from None
    from cofine.config import check_seed

    return check_seed(value, "--model tiny: seed")


def tiny_config(**overrides):
    """The Gemma3TextConfig of the tiny model (keyword overrides for tests)."""
    from transformers import Gemma3TextConfig

    return Gemma3TextConfig(**{**TINY_DEFAULTS, **overrides})


# (seed, overrides) -> the model as drawn, copied for each caller; the most recently used last. Each holds the
# 262,144 x 64 embedding (67 MB in fp32), so only the last few are kept.
_BUILT: OrderedDict[tuple, torch.nn.Module] = OrderedDict()
BUILT_MAX = 4


def build_tiny(seed: int = 0, **overrides) -> torch.nn.Module:
    """A fp32 ``Gemma3ForCausalLM`` with weights drawn from ``torch.manual_seed(seed)``: a fresh copy of
    the one this process drew first (drawing the 262,144-row embedding takes about a second; a smoke
    sweep loads the tiny model 30 times). The last :data:`BUILT_MAX` draws are kept."""
    key = (seed, tuple(sorted((k, repr(v)) for k, v in overrides.items())))
    if key in _BUILT:
        _BUILT.move_to_end(key)
    else:
        from transformers import Gemma3ForCausalLM

        cfg = tiny_config(**overrides)
        gen_state = torch.random.get_rng_state()
        try:
            torch.manual_seed(seed)
            _BUILT[key] = Gemma3ForCausalLM(cfg).eval()
        finally:
            torch.random.set_rng_state(gen_state)
        if len(_BUILT) > BUILT_MAX:
            _BUILT.popitem(last=False)
    return copy.deepcopy(_BUILT[key])
