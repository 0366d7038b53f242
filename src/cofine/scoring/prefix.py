"""Frozen-prefix activations: the hidden states entering decoder layer N, computed once per prompt.

When only the top L − N decoder layers are adapted (``lora.top_layers`` in training, an adapter whose
LoRA layers are all ≥ N in scoring), layers 0..N−1 are the frozen base model's: for a given prompt
they give the same output in every epoch and for every adapter of that base. So the (T, H) hidden
states after layer N − 1 are computed once and kept (bf16 or the compute dtype, in RAM and optionally
on disk), and every later forward pass runs only the top layers on them:

    h_N = layers[0:N](embed(tokens))          # once per prompt, no grad       (T, H)
    g(· | ℓ) = head(norm(layers[N:L](h_N)))   # every step / every model        (6,)

Both passes run the model's own decoder ``forward`` (masks, rotary embeddings, final norm) with the
layers outside the range swapped for :class:`Skip`, so the result equals the full forward pass up to
bf16 rounding (tested). The cache key holds everything that changes ``h_N``: the base model's
identity, the compute dtype, N, the answer prefix and the prompt's token ids — never the adapter, whose
layers are all above N by construction (checked by :func:`check_adapter_split`).
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import uuid
import warnings
from collections.abc import Sequence
from pathlib import Path

import torch
from torch import nn

from cofine.errors import CofineError
from cofine.io import atomic_open, atomic_write_text, parse_json
from cofine.scoring.layers import decoder_layers, skipped
from cofine.scoring.options import answer_logits, length_batches, pad_batch
from cofine.scoring.shared import MIN_SHARED, common_prefix, prefix_batches, shared_bottom_rows

MANIFEST = "MANIFEST.json"
SCHEMA = 1


def bottom_hidden(model: nn.Module, input_ids: torch.Tensor, attention_mask: torch.Tensor, split: int) -> torch.Tensor:
    """(B, T, H) output of decoder layer ``split − 1`` (the input of layer ``split``); no final norm."""
    layers = decoder_layers(model)
    grabbed: dict[str, torch.Tensor] = {}
    hook = layers[split - 1].register_forward_hook(lambda _m, _i, out: grabbed.__setitem__("h", out))
    try:
        with skipped(model, split, len(layers)):
            model.get_decoder()(input_ids=input_ids, attention_mask=attention_mask, use_cache=False)
    finally:
        hook.remove()
    h = grabbed["h"]
    return h[0] if isinstance(h, tuple) else h  # (B, T, H)


def top_hidden(model: nn.Module, hidden: torch.Tensor, attention_mask: torch.Tensor, split: int) -> torch.Tensor:
    """(B, T, H) last hidden state (after the final norm) of layers ``split..L-1`` run on ``hidden``."""
    with skipped(model, 0, split):
        out = model.get_decoder()(inputs_embeds=hidden, attention_mask=attention_mask, use_cache=False)
    return out.last_hidden_state


def prefix_option_logits(
    model: torch.nn.Module, hidden: torch.Tensor, attention_mask: torch.Tensor, option_ids: torch.Tensor, split: int
) -> torch.Tensor:
    """``option_logits`` from cached hidden states h_N (B, T, H) entering layer ``split``: runs layers
    split..L−1 only (module docstring). Equals ``option_logits`` on the tokens up to rounding."""
    return answer_logits(model, top_hidden(model, hidden, attention_mask, split), attention_mask, option_ids)


def adapter_split(loaded) -> int:
    """N a ``LoadedModel``'s adapter can reuse cached prefixes at: the lowest layer it changes; 0 (no cache)
    for the base model or an adapter of every layer."""
    layers = loaded.meta.get("adapted_layers") if loaded.adapter_identity is not None else None
    return min(layers) if layers else 0


def check_adapter_split(adapter_layers: Sequence[int] | None, split: int, adapter: str) -> None:
    """An adapter may reuse prefixes at N = ``split`` only if every layer it changes is ≥ N."""
    if split and (adapter_layers is None or min(adapter_layers) < split):
        where = "every layer" if adapter_layers is None else f"layer {min(adapter_layers)}"
        raise CofineError(
            f"adapter {adapter} changes {where}, below the cached prefix's layer {split}; "
            "score it without --prefix-cache or with a prefix split at or below its lowest layer"
        )


def prefix_setup(
    identity: str, dtype_name: str, split: int, answer_prefix: str, hidden_size: int, share_prefix: bool = False
) -> str:
    """Everything besides the tokens that changes h_N: the cache's key (adapters excluded, see above).
    Rows computed with shared prefixes (:mod:`cofine.scoring.shared`) differ by rounding: another key."""
    key = f"{identity}|{dtype_name}|split={split}|prefix={answer_prefix!r}|hidden={hidden_size}"
    return key + ("|shared-prefix" if share_prefix else "")


def open_prefix_cache(loaded, split: int, root: str | Path | None, share_prefix: bool = False) -> PrefixCache:
    """The cache of a ``LoadedModel``'s base at layer ``split`` (its identity, dtype, answer prefix, width)."""
    hidden = int(loaded.model.config.hidden_size)
    setup = prefix_setup(loaded.identity, loaded.dtype_name, split, loaded.answer_prefix, hidden, share_prefix)
    return PrefixCache(setup, root, share_prefix=share_prefix)


def prefix_rows(
    loaded,
    seqs: Sequence[Sequence[int]],
    split: int,
    root: str | Path | None,
    batch_size: int = 16,
    share_prefix: bool = False,
) -> list[torch.Tensor]:
    """h_N (T_i, H) of every token list for a ``LoadedModel``, from the cache under ``root`` or computed."""
    pad = loaded.tokenizer.pad_token_id or 0
    cache = open_prefix_cache(loaded, split, root, share_prefix)
    return cache.rows(loaded.model, seqs, split, device=loaded.device, batch_size=batch_size, pad_id=pad)


def tokens_key(ids: Sequence[int]) -> str:
    return hashlib.sha256(",".join(map(str, ids)).encode()).hexdigest()[:32]


class PrefixCache:
    """Token ids → (T, H) hidden states entering layer N for one base model, in RAM and under ``root``.

    ``root`` (optional) holds one folder per setup (model identity, dtype, N, answer prefix, width) with
    a MANIFEST.json naming it; a folder whose manifest names another setup is refused. Entries are
    appended as ``chunk-*.pt`` files (atomic, never rewritten), each with a sha256 of its tensors: a
    chunk that does not load or whose checksum fails is deleted with a warning and recomputed.
    With ``share_prefix`` missing rows are computed in batches of prompts that share their first tokens,
    those run once (:mod:`cofine.scoring.shared`); ``setup`` must then say so (:func:`prefix_setup`).
    """

    def __init__(self, setup: str, root: str | Path | None = None, share_prefix: bool = False):
        self.setup = setup
        self.share_prefix = share_prefix
        self._data: dict[str, torch.Tensor] = {}
        self._pending: dict[str, torch.Tensor] = {}
        self.dir: Path | None = None
        if root is not None:
            self.dir = Path(root).expanduser() / hashlib.sha256(setup.encode()).hexdigest()[:16]
            self._open()

    def _open(self) -> None:
        assert self.dir is not None
        manifest = self.dir / MANIFEST
        try:
            self.dir.mkdir(parents=True, exist_ok=True)
            if not manifest.exists():
                atomic_write_text(manifest, json.dumps({"schema": SCHEMA, "setup": self.setup}, indent=2) + "\n")
            held = parse_json(manifest.read_text(encoding="utf-8"), str(manifest),
                              f"delete the folder {self.dir} and run again")
        except OSError as e:
            raise CofineError(f"cannot use prefix cache {self.dir}: {e.strerror}; pass a writable cache folder") from e
        except (ValueError, UnicodeDecodeError):
            raise CofineError(f"prefix cache {manifest} is corrupt; delete the folder {self.dir} and run again") from None
        if not isinstance(held, dict) or held.get("setup") != self.setup or held.get("schema") != SCHEMA:
            got = held.get("setup") if isinstance(held, dict) else held
            raise CofineError(
                f"prefix cache {self.dir} holds activations of {got!r}, not {self.setup!r}; "
                "delete that folder or pass another cache folder"
            )
        for chunk in sorted(self.dir.glob("chunk-*.pt")):
            self._load_chunk(chunk)

    def _load_chunk(self, chunk: Path) -> None:
        try:
            saved = torch.load(chunk, map_location="cpu", weights_only=True, mmap=True)  # shared page cache, no copy
            keys, rows, digest = saved["keys"], saved["rows"], saved["sha256"]
            if len(keys) != len(rows) or _digest(keys, rows) != digest:
                raise ValueError("checksum mismatch")
        except Exception as e:  # noqa: BLE001 - any unreadable chunk is rebuilt, never trusted
            warnings.warn(f"prefix cache chunk {chunk} is unreadable ({e}); deleted, its entries are recomputed", stacklevel=2)
            with contextlib.suppress(OSError):
                chunk.unlink()
            return
        self._data.update(zip(keys, rows, strict=True))

    def __len__(self) -> int:
        return len(self._data)

    def get(self, ids: Sequence[int]) -> torch.Tensor | None:
        return self._data.get(tokens_key(ids))

    def put(self, ids: Sequence[int], row: torch.Tensor) -> None:
        k = tokens_key(ids)
        self._data[k] = row
        if self.dir is not None:
            self._pending[k] = row

    def rows(
        self,
        model: nn.Module,
        seqs: Sequence[Sequence[int]],
        split: int,
        *,
        device: torch.device,
        batch_size: int = 16,
        max_tokens: int | None = 2048,
        pad_id: int = 0,
        flush: bool = True,
    ) -> list[torch.Tensor]:
        """h_N (T_i, H) of every token list, computing the missing ones in length-sorted batches."""
        todo = sorted({tokens_key(s): i for i, s in enumerate(seqs) if self.get(s) is None}.values())
        if todo:
            if self.share_prefix:
                batches = prefix_batches([seqs[i] for i in todo], batch_size, max_tokens)
            else:
                batches = length_batches([len(seqs[i]) for i in todo], batch_size, max_tokens)
            # no_grad, not inference_mode: training feeds the rows to autograd; no autocast: the frozen
            # layers hold no fp32 adapter weights, so training and scoring compute the same h_N
            with torch.no_grad():
                for batch in batches:
                    group = [seqs[todo[j]] for j in batch]
                    for s, row in zip(group, self._compute(model, group, split, device, pad_id), strict=True):
                        self.put(s, row[: len(s)].to("cpu").clone())
            if flush:
                self.flush()
        return [self._data[tokens_key(s)] for s in seqs]

    def _compute(self, model: nn.Module, group: list, split: int, device, pad_id: int) -> Sequence[torch.Tensor]:
        """h_N of one batch of token lists: (B, T, H) padded, or a list of (T_i, H) with shared prefixes."""
        if self.share_prefix:
            p = common_prefix(group)
            if len(group) > 1 and p >= MIN_SHARED:
                return shared_bottom_rows(model, group, p, split, pad_id, device)
        ids, mask = pad_batch(group, pad_id, device)  # (B, T), (B, T)
        return bottom_hidden(model, ids, mask, split)  # (B, T, H)

    def flush(self) -> None:
        """Append the entries added since the last flush as one new chunk file."""
        if not self._pending or self.dir is None:
            return
        keys, rows = list(self._pending), list(self._pending.values())
        name = f"chunk-{os.getpid()}-{uuid.uuid4().hex[:12]}.pt"
        with atomic_open(self.dir / name, "wb") as f:
            torch.save({"keys": keys, "rows": rows, "sha256": _digest(keys, rows)}, f)
        self._pending.clear()


def _digest(keys: Sequence[str], rows: Sequence[torch.Tensor]) -> str:
    h = hashlib.sha256()
    for k, r in zip(keys, rows, strict=True):
        h.update(k.encode())
        h.update(str(tuple(r.shape)).encode())
        h.update(r.contiguous().view(torch.uint8).numpy().tobytes())
    return h.hexdigest()
