"""Scoring: the LLM g and its confidence scores g(a | ℓ) over the six options (paper §2, eq. 1).

The only stage that runs the language model for inference; training reuses ``option_logits``.
"""

from cofine.scoring.device import cpu_supports_bf16, resolve_device, resolve_dtype
from cofine.scoring.gguf import cache_root, embedded_dir, embedded_identity
from cofine.scoring.models import (
    ADAPTER_META,
    EMBEDDED,
    LoadedModel,
    check_model,
    check_option_tokens,
    embedded_tokenizer,
    load_model,
    wrap_model,
)
from cofine.scoring.options import (
    check_lengths,
    encode_prompts,
    length_batches,
    option_logits,
    pad_batch,
    row_option_ids,
)
from cofine.scoring.results import score_rows, scores_header
from cofine.scoring.scorer import Scorer
from cofine.scoring.shard import Shard
from cofine.scoring.tiny import build_tiny, is_tiny_model, tiny_config

__all__ = [
    "ADAPTER_META",
    "EMBEDDED",
    "LoadedModel",
    "Scorer",
    "Shard",
    "build_tiny",
    "cache_root",
    "check_lengths",
    "check_model",
    "check_option_tokens",
    "cpu_supports_bf16",
    "embedded_dir",
    "embedded_identity",
    "embedded_tokenizer",
    "encode_prompts",
    "is_tiny_model",
    "length_batches",
    "load_model",
    "option_logits",
    "row_option_ids",
    "wrap_model",
    "pad_batch",
    "resolve_device",
    "resolve_dtype",
    "score_rows",
    "scores_header",
    "tiny_config",
]
