"""On-disk cache of option probabilities, keyed by (model, adapter, dtype, answer prefix, prompt, K).

Each flush writes a new ``.npz`` chunk atomically (temp file + rename) and never rewrites an old
one, so several processes (shards) may share a cache folder and a killed run loses at most the
entries since its last flush. A cached row is the exact float32 array computed before.
"""

from __future__ import annotations

import contextlib
import hashlib
import os
import uuid
import warnings
from pathlib import Path

import numpy as np

from cofine.errors import CofineError
from cofine.io import atomic_open, atomic_write_text
from cofine.labels import MAX_OPTIONS, MIN_OPTIONS


def prompt_key(prompt: str, k: int) -> str:
    """The key of ``prompt`` asked with ``k`` options (the same text with other options is another question)."""
    return hashlib.sha256(f"{k}\0{prompt}".encode()).hexdigest()[:32]


SUM_TOLERANCE = 1e-3  # a float32 softmax row sums to 1 within this (the scores reader's tolerance)


def _digest(keys: np.ndarray, probs: np.ndarray) -> str:
    h = hashlib.sha256()
    for a in (keys, probs):
        h.update(f"{a.dtype.str}{a.shape}".encode())
        h.update(np.ascontiguousarray(a).tobytes())
    return h.hexdigest()


def _read_chunk(path: Path) -> dict[str, np.ndarray]:
    """key → (K,) row of one chunk, checked: its checksum (when it has one: chunks of older versions
    have none), shapes, and every row a probability vector of 2..26 options, NaN-padded after its K
    (a chunk pads rows to its widest row). Raises ValueError (or the loader's error) otherwise."""
    with np.load(path, allow_pickle=False) as z:
        keys, probs = z["keys"], z["probs"]
        digest = str(z["sha256"]) if "sha256" in z.files else None
    if keys.ndim != 1 or keys.dtype.kind != "U" or probs.ndim != 2 or len(keys) != len(probs):
        raise ValueError(f"keys {keys.dtype}{keys.shape} and probs {probs.dtype}{probs.shape} do not match")
    if probs.dtype != np.float32:
        raise ValueError(f"probs are {probs.dtype}, not float32")
    if digest is not None and digest != _digest(keys, probs):
        raise ValueError("checksum mismatch")
    nan = np.isnan(probs)
    k = (~nan).sum(axis=1)
    if probs.shape[1] and (np.any(nan[:, :-1] & ~nan[:, 1:]) or np.any(k < MIN_OPTIONS) or np.any(k > MAX_OPTIONS)):
        raise ValueError(f"a row is not {MIN_OPTIONS}..{MAX_OPTIONS} probabilities followed by NaN padding")
    vals = np.where(nan, 0.0, probs.astype(np.float64))
    if not np.all(np.isfinite(vals)) or np.any(vals < 0) or np.any(np.abs(vals.sum(axis=1) - 1.0) > SUM_TOLERANCE):
        raise ValueError("a row is not a probability vector (finite, non-negative, summing to 1)")
    return {key: row[: n].astype(np.float32) for key, row, n in zip(keys.tolist(), probs, k.tolist(), strict=True)}


class ScoreCache:
    """(prompt, K) → (K,) float32 probabilities for one scoring setup, stored under ``root/<setup hash>/``."""

    def __init__(self, root: str | Path, setup: str):
        self.setup = setup
        self.dir = Path(root).expanduser() / hashlib.sha256(setup.encode()).hexdigest()[:16]
        try:
            self.dir.mkdir(parents=True, exist_ok=True)
        except OSError as e:
            raise CofineError(
                f"cannot create score cache {self.dir}: {e.strerror}; pass a writable --cache"
            ) from e
        if not (self.dir / "SETUP.txt").exists():  # human-readable note of what the folder holds
            atomic_write_text(self.dir / "SETUP.txt", setup + "\n")
        self._data: dict[str, np.ndarray] = {}
        self._pending: dict[str, np.ndarray] = {}
        self._load()

    def _load(self) -> None:
        for f in sorted(self.dir.glob("chunk-*.npz")):
            try:
                rows = _read_chunk(f)
            except Exception as e:  # noqa: BLE001 - truncated, tampered or foreign: recomputed, never trusted
                warnings.warn(f"score cache chunk {f} is unusable ({e}); deleted, its entries are recomputed",
                              stacklevel=2)
                with contextlib.suppress(OSError):
                    f.unlink()
                continue
            self._data.update(rows)

    def __len__(self) -> int:
        return len(self._data)

    def get(self, prompt: str, k: int) -> np.ndarray | None:
        return self._data.get(prompt_key(prompt, k))

    def put(self, prompt: str, probs: np.ndarray) -> None:
        row = np.asarray(probs, dtype=np.float32)
        row = row[~np.isnan(row)]  # (K,)
        key = prompt_key(prompt, len(row))
        self._data[key] = row
        self._pending[key] = row

    def flush(self) -> None:
        """Write the entries added since the last flush as one new chunk file."""
        if not self._pending:
            return
        keys = np.array(list(self._pending), dtype="U32")
        rows = list(self._pending.values())
        probs = np.full((len(rows), max(len(r) for r in rows)), np.nan, dtype=np.float32)  # (n, K), NaN-padded
        for i, r in enumerate(rows):
            probs[i, : len(r)] = r
        name = f"chunk-{os.getpid()}-{uuid.uuid4().hex[:12]}.npz"
        with atomic_open(self.dir / name, "wb") as f:
            np.savez(f, keys=keys, probs=probs, sha256=np.array(_digest(keys, probs)))
        self._pending.clear()
