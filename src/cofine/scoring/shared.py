"""Shared-prefix passes: a batch's common first tokens run once, each prompt then runs only its own tokens.

The steps of one scenario share the prompt header, the mission and the start of the observation (about a
third of a ``focus`` scenario's tokens). Attention is causal, so the keys and values of those tokens, and
their hidden states, do not depend on what follows. A batch whose prompts start with the same P tokens is
run as

    cache, h_prefix = layers(tokens[:P])                      # once per batch, (1, P, H)
    h_b = layers(tokens_b[P:] | cache expanded to B rows)    # each row's own tokens, (B, S, H)

which equals running every prompt in full up to floating-point rounding (the matmuls see other shapes),
so it is an opt-in mode (``Scorer(share_prefix=True)``) with its own cache keys, never mixed with rows
computed the plain way. The same two passes run the frozen bottom layers (hidden states entering layer N,
:mod:`cofine.scoring.prefix`) and the top layers over cached hidden states.

Batches come from :func:`prefix_batches`: prompts sorted by their token ids (so a scenario's steps, which
share the longest prefixes, sit together), cut so that rows × longest own part stays within the token
budget.
"""

from __future__ import annotations

import contextlib
import inspect
from collections.abc import Sequence

import torch
from torch import nn

from cofine.errors import CofineError
from cofine.scoring.layers import decoder_layers, pad_hidden, skipped
from cofine.scoring.options import answer_logits, pad_batch

# below this many shared tokens a batch runs the plain way: the extra pass would cost more than it saves
MIN_SHARED = 8


def common_prefix(seqs: Sequence[Sequence[int]]) -> int:
    """Length of the token prefix every sequence shares, leaving each at least one token of its own."""
    if not seqs:
        return 0
    first = seqs[0]
    n = min(len(s) for s in seqs) - 1
    for s in seqs[1:]:
        i = 0
        while i < n and s[i] == first[i]:
            i += 1
        n = i
    return max(n, 0)


def prefix_batches(seqs: Sequence[Sequence[int]], batch_size: int, max_tokens: int | None) -> list[list[int]]:
    """Indices grouped into batches of prompts that share long prefixes.

    Prompts are sorted by token ids (ties by index), so the plan does not depend on the input order or on
    the number of processes. A batch holds at most ``batch_size`` rows and, with ``max_tokens``, at most
    that many tokens in rows × (longest row − shared prefix) + shared prefix; a row over budget goes alone.
    """
    if batch_size < 1:
        raise CofineError(f"--batch-size {batch_size} must be at least 1")
    order = sorted(range(len(seqs)), key=lambda i: (tuple(seqs[i]), i))
    batches: list[list[int]] = []
    cur: list[int] = []
    longest = 0
    for i in order:
        if cur:
            # sorted order: the prefix shared by the run cur + [i] is the one of its first and last rows
            p = common_prefix([seqs[cur[0]], seqs[i]])
            width = max(longest, len(seqs[i]))
            cost = (len(cur) + 1) * (width - p) + p
            if len(cur) >= batch_size or (max_tokens and cost > max_tokens):
                batches.append(cur)
                cur, longest = [], 0
        cur.append(i)
        longest = max(longest, len(seqs[i]))
    if cur:
        batches.append(cur)
    return batches


def _cache_kwarg(decoder: nn.Module) -> str:
    """The name the decoder's forward takes the KV cache under (transformers renamed it)."""
    params = inspect.signature(decoder.forward).parameters
    return "cache" if "cache" in params else "past_key_values"


def _new_cache(decoder: nn.Module):
    from transformers import DynamicCache

    return DynamicCache(config=decoder.config)


def _fill_skipped(cache, n_layers: int, length: int, like: torch.Tensor) -> None:
    """Give the layers a pass skipped placeholder entries of ``length`` tokens.

    The mask builder reads the past length off the cache's first layer (and its first full-attention
    layer); layers swapped for ``Skip`` never write theirs, so without this they would report 0.
    Skipped layers never read these entries.
    """
    layers = getattr(cache, "layers", None)
    if layers is None:
        raise CofineError("this transformers version's cache has no layer list; run without share_prefix")
    for i in range(n_layers):
        layer = layers[i] if i < len(layers) else None
        if layer is None or not getattr(layer, "is_initialized", False) or layer.keys is None or layer.keys.numel() == 0:
            ref = next(lay for lay in layers if getattr(lay, "is_initialized", False) and lay.keys is not None)
            b, h, _, d = ref.keys.shape
            z = like.new_zeros((b, h, length, d))
            cache.update(z, z, i)


@contextlib.contextmanager
def _only_layers(model: nn.Module, lo: int, hi: int):
    """Run decoder layers lo..hi-1 only (the others return their input)."""
    n = len(decoder_layers(model))
    with skipped(model, 0, lo), skipped(model, hi, n):
        yield


def _grab(model: nn.Module, lo: int, hi: int, final: bool, **inputs) -> torch.Tensor:
    """(B, T, H): the decoder's last hidden state (``final``, after the norm) or layer hi−1's output."""
    decoder = model.get_decoder()
    if final:
        with _only_layers(model, lo, hi):
            return decoder(**inputs).last_hidden_state
    grabbed: dict[str, torch.Tensor] = {}
    hook = decoder_layers(model)[hi - 1].register_forward_hook(lambda _m, _i, out: grabbed.__setitem__("h", out))
    try:
        with _only_layers(model, lo, hi):
            decoder(**inputs)
    finally:
        hook.remove()
    h = grabbed["h"]
    return h[0] if isinstance(h, tuple) else h


def shared_pass(
    model: nn.Module,
    prefix: torch.Tensor,
    suffix: torch.Tensor,
    suffix_mask: torch.Tensor,
    lo: int,
    hi: int,
    final: bool,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Layers lo..hi−1 on a shared prefix once, then on every row's own tokens over its keys and values.

    ``prefix``: (1, P) token ids or (1, P, H) hidden states entering layer ``lo``; ``suffix``: (B, S) or
    (B, S, H), right padded, with ``suffix_mask`` (B, S). Returns (prefix states (1, P, H), row states
    (B, S, H)): after the final norm when ``final`` (the model's last hidden state), else layer hi−1's output.
    """
    decoder = model.get_decoder()
    n_layers = len(decoder_layers(model))
    key = "input_ids" if prefix.dtype == torch.long else "inputs_embeds"
    kw = _cache_kwarg(decoder)
    cache = _new_cache(decoder)
    p = prefix.shape[1]
    ones = torch.ones((1, p), dtype=torch.long, device=prefix.device)
    h_prefix = _grab(model, lo, hi, final, **{key: prefix, "attention_mask": ones, kw: cache, "use_cache": True})
    _fill_skipped(cache, n_layers, p, h_prefix)
    b = suffix.shape[0]
    if b > 1:
        cache.batch_repeat_interleave(b)
    mask = torch.cat([ones.expand(b, p), suffix_mask.to(ones.device, torch.long)], dim=1)  # (B, P + S)
    h_rows = _grab(model, lo, hi, final, **{key: suffix, "attention_mask": mask, kw: cache, "use_cache": True})
    return h_prefix, h_rows


def _split_ids(seqs: Sequence[Sequence[int]], p: int, pad_id: int, device) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """(1, P) shared ids, (B, S) own ids right padded, (B, S) their mask."""
    prefix = torch.as_tensor(list(seqs[0][:p]), dtype=torch.long, device=device)[None]  # (1, P)
    own, mask = pad_batch([s[p:] for s in seqs], pad_id, device)  # (B, S), (B, S)
    return prefix, own, mask


def shared_option_logits(
    model: nn.Module, seqs: Sequence[Sequence[int]], option_ids: torch.Tensor, p: int, pad_id: int, device
) -> torch.Tensor:
    """(B, K) ``option_logits`` of token lists that share their first ``p`` tokens, the prefix run once."""
    prefix, own, mask = _split_ids(seqs, p, pad_id, device)
    _, h = shared_pass(model, prefix, own, mask, 0, len(decoder_layers(model)), final=True)  # (B, S, H)
    return answer_logits(model, h, mask, option_ids)


def shared_top_logits(
    model: nn.Module, rows: Sequence[torch.Tensor], option_ids: torch.Tensor, p: int, split: int, device
) -> torch.Tensor:
    """(B, K) option logits from cached hidden states h_N (T_i, H) whose first ``p`` positions hold the
    same tokens: layers split..L−1 on the first row's p states once, then on each row's own states."""
    prefix = rows[0][:p].to(device)[None]  # (1, P, H)
    own, mask = pad_hidden([r[p:] for r in rows], device)  # (B, S, H), (B, S)
    _, h = shared_pass(model, prefix, own, mask, split, len(decoder_layers(model)), final=True)  # (B, S, H)
    return answer_logits(model, h, mask, option_ids)


def shared_bottom_rows(
    model: nn.Module, seqs: Sequence[Sequence[int]], p: int, split: int, pad_id: int, device
) -> list[torch.Tensor]:
    """h_N (T_i, H) entering layer ``split`` of token lists that share their first ``p`` tokens: the shared
    states once, each row's own after them."""
    prefix, own, mask = _split_ids(seqs, p, pad_id, device)
    h_prefix, h = shared_pass(model, prefix, own, mask, 0, split, final=False)  # (1, P, H), (B, S, H)
    return [torch.cat([h_prefix[0], h[b, : len(s) - p]]) for b, s in enumerate(seqs)]
