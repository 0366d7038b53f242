"""Atomic file writing, JSON Lines I/O and run provenance (versions, hashes)."""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import platform
import sys
import tempfile
from collections.abc import Iterable, Iterator
from pathlib import Path
from typing import IO, Any

from cofine.errors import CofineError


@contextlib.contextmanager
def atomic_open(path: str | Path, mode: str = "w", overwrite: bool = True) -> Iterator[IO[Any]]:
    """Write to a temp file beside ``path`` and rename it into place only on success.

    On any exception the temp file is removed, so no half-written file is ever left behind.
    """
    path = Path(path)
    if path.exists() and not overwrite:
        raise CofineError(f"{path} already exists; pass --overwrite to replace it or choose another path")
    parent = path.parent if str(path.parent) else Path(".")
    try:
        parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=parent, prefix=f".{path.name}.", suffix=".tmp")
    except OSError as e:
        raise CofineError(f"cannot write {path}: {e.strerror}; choose a writable path") from e
    try:
        with os.fdopen(fd, mode, encoding=None if "b" in mode else "utf-8") as f:
            yield f
            f.flush()
            os.fsync(f.fileno())
        os.chmod(tmp, 0o644)  # mkstemp creates 0600; results are meant to be shared
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise


def atomic_write_text(path: str | Path, text: str, overwrite: bool = True) -> None:
    with atomic_open(path, "w", overwrite=overwrite) as f:
        f.write(text)


def atomic_write_json(path: str | Path, obj: Any, overwrite: bool = True) -> None:
    atomic_write_text(path, json.dumps(obj, indent=2, sort_keys=True) + "\n", overwrite=overwrite)


def write_jsonl(path: str | Path, records: Iterable[dict], overwrite: bool = True) -> int:
    """Write records as JSON Lines atomically; returns the number written."""
    n = 0
    with atomic_open(path, "w", overwrite=overwrite) as f:
        for rec in records:
            f.write(json.dumps(rec, separators=(",", ":"), sort_keys=False) + "\n")
            n += 1
    return n


def iter_jsonl(path: str | Path, fix: str = "regenerate it") -> Iterator[tuple[int, Any]]:
    """(line number, parsed value) for each non-blank line; malformed JSON names file:line and ``fix``."""
    with Path(path).open(encoding="utf-8") as f:
        for lineno, line in enumerate(f, 1):
            if not line.strip():
                continue
            try:
                yield lineno, json.loads(line)
            except json.JSONDecodeError as e:
                raise CofineError(
                    f"{path}:{lineno} is not valid JSON ({e.msg}); the file is malformed or truncated, {fix}"
                ) from None


def read_jsonl(path: str | Path) -> list[dict]:
    """Read a JSON Lines file, failing with the file and line number on malformed input."""
    path = Path(path)
    if not path.is_file():
        raise CofineError(f"{path} does not exist or is not a file; give the path of a JSON Lines file")
    out: list[dict] = []
    for lineno, rec in iter_jsonl(path):
        if not isinstance(rec, dict):
            raise CofineError(f"{path}:{lineno} is not a JSON object; regenerate the file")
        out.append(rec)
    return out


def sha256_file(path: str | Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def versions() -> dict[str, str]:
    """Versions of Python, the platform and the libraries a result depends on."""
    from importlib import metadata

    out = {"python": sys.version.split()[0], "platform": platform.platform()}
    for pkg in ("cofine", "torch", "transformers", "peft", "accelerate", "minigrid", "gymnasium", "numpy"):
        try:
            out[pkg] = metadata.version(pkg)
        except metadata.PackageNotFoundError:
            out[pkg] = "not installed"
    return out
