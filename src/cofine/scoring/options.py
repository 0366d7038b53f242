"""g(a | ℓ): the option-token logits at the answer position (paper §2, eq. 1).

``option_logits`` runs the decoder body once, takes the hidden state at each row's last real token
and multiplies it only by the LM-head rows of the option tokens (e.g. "0".."5") — (B, K) instead of the
(B, T, |V|) full-vocabulary logits (|V| = 262,144 for Gemma 3). It is differentiable, so the
fine-tuning losses (Alg. 2) use it too. Rows may offer different options: ``option_ids`` is then
(B, K) with ``OPTION_PAD`` after a row's own options, and those logits are −inf (``row_option_ids``).
"""

from __future__ import annotations

from collections.abc import Sequence

import torch

from cofine.errors import CofineError

OPTION_PAD = -1  # in a (B, K) option_ids: no option here (the row has fewer than K)


def _decoder_and_head(model: torch.nn.Module) -> tuple[torch.nn.Module, torch.nn.Module]:
    """The decoder body and LM head of a causal LM (a ``PeftModel`` forwards to its base model)."""
    decoder = model.get_decoder()
    head = model.get_output_embeddings()
    if decoder is None or head is None:
        raise CofineError(f"{type(model).__name__} has no decoder/LM head; pass a causal language model")
    return decoder, head


def option_logits(
    model: torch.nn.Module,
    input_ids: torch.Tensor,
    attention_mask: torch.Tensor,
    option_ids: torch.Tensor,
) -> torch.Tensor:
    """Next-token logits of the option tokens at the last non-pad position of each row.

    input_ids, attention_mask: (B, T), right padded. option_ids: (K,). Returns (B, K) in the
    compute dtype; equals ``model(...).logits[b, last_b, option_ids]`` including Gemma's final
    logit soft-capping.
    """
    decoder, _ = _decoder_and_head(model)
    out = decoder(input_ids=input_ids, attention_mask=attention_mask, use_cache=False)
    return answer_logits(model, out.last_hidden_state, attention_mask, option_ids)


def answer_logits(
    model: torch.nn.Module, hidden: torch.Tensor, attention_mask: torch.Tensor, option_ids: torch.Tensor
) -> torch.Tensor:
    """(B, K) option logits from the decoder's last hidden state (B, T, H) at each row's last real token.

    ``option_ids`` (K,) are every row's options; (B, K) gives each row its own, −inf at ``OPTION_PAD``.
    """
    _, head = _decoder_and_head(model)
    positions = torch.arange(hidden.shape[1], device=hidden.device)  # (T,)
    last = (attention_mask.to(hidden.device, torch.long) * positions).argmax(dim=1)  # (B,) last real token
    h_last = hidden[torch.arange(hidden.shape[0], device=hidden.device), last]  # (B, H)
    option_ids = option_ids.to(h_last.device)
    if option_ids.ndim == 2:
        return _row_logits(model, head, h_last, option_ids)
    if type(head) is torch.nn.Linear:
        weight = head.weight[option_ids]  # (K, H)
        bias = head.bias[option_ids] if head.bias is not None else None  # (K,)
        logits = torch.nn.functional.linear(h_last, weight.to(h_last.dtype), bias)  # (B, K)
    else:  # e.g. a LoRA-wrapped head: full vocabulary, but at one position per row only
        logits = head(h_last)[:, option_ids]  # (B, K)
    cap = getattr(getattr(model, "config", None), "final_logit_softcapping", None)
    if cap:
        logits = torch.tanh(logits / cap) * cap
    return logits


def _row_logits(model, head, h_last: torch.Tensor, option_ids: torch.Tensor) -> torch.Tensor:
    """(B, K) logits of each row's own option ids (B, K); −inf where a row has no option."""
    present = option_ids != OPTION_PAD  # (B, K)
    ids = option_ids.clamp_min(0)  # (B, K)
    if type(head) is torch.nn.Linear:
        weight = head.weight[ids].to(h_last.dtype)  # (B, K, H)
        logits = torch.einsum("bh,bkh->bk", h_last, weight)  # (B, K)
        if head.bias is not None:
            logits = logits + head.bias[ids].to(logits.dtype)
    else:
        logits = head(h_last).gather(1, ids)  # (B, K)
    cap = getattr(getattr(model, "config", None), "final_logit_softcapping", None)
    if cap:
        logits = torch.tanh(logits / cap) * cap
    return logits.masked_fill(~present, float("-inf"))


def row_option_ids(loaded, ks: Sequence[int]) -> torch.Tensor:
    """The option ids of rows with ``ks`` options: (K,) when every row has the same K (one shared head
    slice), else (B, max K) padded with ``OPTION_PAD``. ``loaded`` is a ``LoadedModel``."""
    if len(set(ks)) == 1:
        return loaded.ids_for(ks[0])
    width = max(ks)
    out = torch.full((len(ks), width), OPTION_PAD, dtype=torch.long)  # (B, K)
    for r, k in enumerate(ks):
        out[r, :k] = loaded.ids_for(k).cpu()
    return out


def encode_prompts(
    tokenizer, prompts: Sequence[str], answer_prefix: str | Sequence[str] = " "
) -> list[list[int]]:
    """Token ids of ``prompt + answer_prefix`` for each prompt (the tokenizer adds BOS); a sequence of
    prefixes gives each prompt its own (``LoadedModel.prefix_for`` of its number of options)."""
    if not prompts:
        return []
    prefixes = [answer_prefix] * len(prompts) if isinstance(answer_prefix, str) else list(answer_prefix)
    enc = tokenizer([p + a for p, a in zip(prompts, prefixes, strict=True)])["input_ids"]
    return [list(ids) for ids in enc]


def check_lengths(
    lengths: Sequence[int], max_length: int, labels: Sequence[str] | None = None, source: str = "prompt"
) -> None:
    """Fail on the first prompt longer than the model's context, naming it and the fix."""
    for i, n in enumerate(lengths):
        if n > max_length:
            name = labels[i] if labels is not None else f"{source} {i}"
            raise CofineError(
                f"{name} is {n} tokens, longer than the model's context of {max_length} tokens; "
                "use --style compact, a model with a longer context, or shorter scenarios"
            )


def pad_batch(
    sequences: Sequence[Sequence[int]], pad_id: int = 0, device: torch.device | str | None = None
) -> tuple[torch.Tensor, torch.Tensor]:
    """Right-pad token lists into ``input_ids`` (B, T) and ``attention_mask`` (B, T)."""
    if not sequences:
        raise CofineError("pad_batch got no sequences; pass at least one prompt")
    width = max(len(s) for s in sequences)
    ids = torch.full((len(sequences), width), pad_id, dtype=torch.long)  # (B, T)
    mask = torch.zeros((len(sequences), width), dtype=torch.long)  # (B, T)
    for i, s in enumerate(sequences):
        ids[i, : len(s)] = torch.as_tensor(list(s), dtype=torch.long)
        mask[i, : len(s)] = 1
    return ids.to(device) if device else ids, mask.to(device) if device else mask


def length_batches(lengths: Sequence[int], batch_size: int, max_tokens: int | None = None) -> list[list[int]]:
    """Indices grouped into batches of similar length (sorted longest first, stable).

    A batch holds at most ``batch_size`` rows and, when ``max_tokens`` is set, at most
    ``max_tokens`` padded tokens (rows × longest row); a row longer than ``max_tokens`` goes alone.
    """
    if batch_size < 1:
        raise CofineError(f"--batch-size {batch_size} must be at least 1")
    order = sorted(range(len(lengths)), key=lambda i: (-lengths[i], i))
    batches: list[list[int]] = []
    cur: list[int] = []
    for i in order:
        width = lengths[cur[0]] if cur else lengths[i]  # longest row of the batch comes first
        if cur and (len(cur) >= batch_size or (max_tokens and width * (len(cur) + 1) > max_tokens)):
            batches.append(cur)
            cur = []
        cur.append(i)
    if cur:
        batches.append(cur)
    return batches
