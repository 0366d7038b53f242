"""On-disk cache of option probabilities, keyed by (model, adapter, dtype, answer prefix, prompt, K).

Each flush writes a new ``.npz`` chunk atomically (temp file + rename) and never rewrites an old
one, so several processes (shards) may share a cache folder and a killed run loses at most the
entries since its last flush. A cached row is the exact float32 array computed before.
"""

from __future__ import annotations

import hashlib
import os
import uuid
from pathlib import Path

import numpy as np

from cofine.errors import CofineError
from cofine.io import atomic_open, atomic_write_text


def prompt_key(prompt: str, k: int) -> str:
    """The key of ``prompt`` asked with ``k`` options (the same text with other options is another question)."""
    return hashlib.sha256(f"{k}\0{prompt}".encode()).hexdigest()[:32]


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
                with np.load(f) as z:
                    keys, probs = z["keys"], z["probs"]
            except (OSError, ValueError, KeyError):
                continue  # unreadable chunk (e.g. foreign file): ignore, it will be recomputed
            for k, p in zip(keys.tolist(), probs, strict=True):
                self._data[k] = p[~np.isnan(p)].astype(np.float32)  # a chunk pads shorter rows with NaN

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
            np.savez(f, keys=keys, probs=probs)
        self._pending.clear()
