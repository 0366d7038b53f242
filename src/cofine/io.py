"""Atomic file writing, validated text/JSON/JSON Lines reading and run provenance (versions, hashes).

Every writer goes through :func:`atomic_open` (one file) or :func:`atomic_files` (a logical output
of several files, committed all-or-nothing); a full or read-only disk is a :class:`CofineError`
naming the file, and the target is left as it was. Every reader of a text format goes through
:func:`read_text` / :func:`iter_jsonl`, so binary, gzip or non-UTF-8 input is an error naming the
file and line, never a traceback.
"""

from __future__ import annotations

import contextlib
import errno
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

# errors of the disk rather than of the program: reported as "cannot write PATH: <reason>; <fix>"
_DISK_ERRNOS = {errno.ENOSPC, errno.EDQUOT, errno.EFBIG, errno.EROFS, errno.EIO, errno.EACCES, errno.EPERM}
GZIP_MAGIC = b"\x1f\x8b"


def write_error(path: str | Path, e: OSError) -> CofineError:
    """The CofineError for a failed write of ``path`` (disk full, read-only, no permission)."""
    reason = e.strerror or str(e)
    if e.errno in (errno.ENOSPC, errno.EDQUOT):
        fix = "free space on that disk and run the command again (nothing was replaced)"
    elif e.errno in (errno.EROFS, errno.EACCES, errno.EPERM):
        fix = "choose a writable path"
    else:
        fix = "check the disk and run the command again"
    return CofineError(f"cannot write {path}: {reason}; {fix}")


class DiskFullError(CofineError):
    """A full disk, already explained to the user (which sub-run, what to do)."""


def is_disk_full(exc: BaseException) -> bool:
    """True if ``exc`` or anything in its cause chain is ENOSPC (also torch/safetensors' wrapped errors)."""
    seen: set[int] = set()
    e: BaseException | None = exc
    while e is not None and id(e) not in seen:
        seen.add(id(e))
        if isinstance(e, OSError) and e.errno in (errno.ENOSPC, errno.EDQUOT):
            return True
        if "No space left on device" in str(e) or "Disk quota exceeded" in str(e):
            return True
        e = e.__cause__ or e.__context__
    return False


@contextlib.contextmanager
def disk_full_means(message: str) -> Iterator[None]:
    """A full disk inside (:func:`is_disk_full`) becomes ``DiskFullError(message)``, ``message`` saying what
    was being written and how to go on; a DiskFullError raised inside already says so and passes unchanged."""
    try:
        yield
    except BaseException as e:
        if is_disk_full(e) and not isinstance(e, DiskFullError):
            raise DiskFullError(message) from e
        raise


def check_output_file(
    path: str | Path, flag: str = "--out", overwrite: bool = False, inputs: Iterable[str | Path | None] = ()
) -> Path:
    """Fail before any work if output file ``path`` is a directory, is one of the command's ``inputs``,
    exists (without overwrite) or cannot be created; returns it as a Path."""
    out = Path(path)
    if out.is_dir():
        raise CofineError(f"{flag} {out} is a directory; give the path of a file to write")
    for src in inputs:
        if src is not None and out.exists() and Path(src).exists() and os.path.samefile(out, src):
            raise CofineError(f"{flag} {out} is also an input of this command; write the result to another file")
    if out.exists() and not overwrite:
        raise CofineError(f"{out} already exists; pass --overwrite to replace it or choose another {flag}")
    parent = out.parent if str(out.parent) else Path(".")
    while not parent.exists() and parent != parent.parent:
        parent = parent.parent
    writable = parent.is_dir() and os.access(parent, os.W_OK)
    if writable:  # access() says yes to root everywhere (e.g. /proc, read-only mounts): really try
        try:
            with tempfile.TemporaryFile(dir=parent):
                pass
        except OSError:
            writable = False
    if not writable:
        raise CofineError(f"cannot write {out}: {parent} is not a writable directory; choose a writable {flag}")
    return out


@contextlib.contextmanager
def _temp_beside(path: Path, mode: str) -> Iterator[tuple[IO[Any], str]]:
    """Open a temp file beside ``path``; yields (file, temp path); fsyncs on success, removes it on error."""
    if path.is_dir():
        raise CofineError(f"{path} is a directory; give the path of a file to write")
    parent = path.parent if str(path.parent) else Path(".")
    try:
        parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=parent, prefix=f".{path.name}.", suffix=".tmp")
    except OSError as e:
        raise CofineError(f"cannot write {path}: {e.strerror}; choose a writable path") from e
    try:
        with os.fdopen(fd, mode, encoding=None if "b" in mode else "utf-8") as f:
            yield f, tmp
            f.flush()
            os.fsync(f.fileno())
        os.chmod(tmp, 0o644)  # mkstemp creates 0600; results are meant to be shared
    except BaseException as e:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        if isinstance(e, OSError) and e.errno in _DISK_ERRNOS:
            raise write_error(path, e) from e
        raise


@contextlib.contextmanager
def atomic_open(path: str | Path, mode: str = "w", overwrite: bool = True) -> Iterator[IO[Any]]:
    """Write to a temp file beside ``path`` and rename it into place only on success.

    On any exception the temp file is removed, so no half-written file is ever left behind; a full
    or read-only disk is a CofineError naming ``path``.
    """
    path = Path(path)
    if path.exists() and not overwrite:
        raise CofineError(f"{path} already exists; pass --overwrite to replace it or choose another path")
    with _temp_beside(path, mode) as (f, tmp):
        yield f
    try:
        os.replace(tmp, path)
    except OSError as e:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise write_error(path, e) from e


class AtomicFiles:
    """The files of one logical output, written to temp names; see :func:`atomic_files`."""

    def __init__(self) -> None:
        self.temps: list[tuple[str, Path]] = []  # (temp path, final path) in commit order

    @contextlib.contextmanager
    def open(self, path: str | Path, mode: str = "w") -> Iterator[IO[Any]]:
        """A temp file for ``path``; renamed into place when the whole group succeeds."""
        with _temp_beside(Path(path), mode) as (f, tmp):
            yield f
        self.temps.append((tmp, Path(path)))

    def temp_of(self, path: str | Path) -> str:
        """The temp file written for ``path`` (e.g. to hash it before it is committed)."""
        for tmp, final in self.temps:
            if final == Path(path):
                return tmp
        raise KeyError(path)


@contextlib.contextmanager
def atomic_files(overwrite: bool = True) -> Iterator[AtomicFiles]:
    """Commit several files all-or-nothing: each is written in full to a temp name first, and only when
    every one succeeded are they renamed into place, in the order they were opened (put the marker that
    vouches for the others, e.g. a ``.meta.json`` holding their sha256, last). A failure while writing
    leaves the old files untouched and no temp file behind. A kill between two renames (microseconds)
    leaves new data beside an old marker, which readers detect by the marker's sha256.
    """
    group = AtomicFiles()
    try:
        yield group
        for _, final in group.temps:
            if final.exists() and not overwrite:
                raise CofineError(f"{final} already exists; pass --overwrite to replace it or choose another path")
        for tmp, final in group.temps:
            try:
                os.replace(tmp, final)
            except OSError as e:
                raise write_error(final, e) from e
    finally:
        for tmp, _ in group.temps:
            with contextlib.suppress(OSError):
                os.unlink(tmp)


def atomic_write_text(path: str | Path, text: str, overwrite: bool = True) -> None:
    with atomic_open(path, "w", overwrite=overwrite) as f:
        f.write(text)


def atomic_write_json(path: str | Path, obj: Any, overwrite: bool = True) -> None:
    atomic_write_text(path, json.dumps(obj, indent=2, sort_keys=True) + "\n", overwrite=overwrite)


def dump_jsonl(f: IO[str], records: Iterable[dict]) -> int:
    """Write records as JSON Lines to an open text file; returns the number written."""
    n = 0
    for rec in records:
        f.write(json.dumps(rec, separators=(",", ":"), sort_keys=False) + "\n")
        n += 1
    return n


def write_jsonl(path: str | Path, records: Iterable[dict], overwrite: bool = True) -> int:
    """Write records as JSON Lines atomically; returns the number written."""
    with atomic_open(path, "w", overwrite=overwrite) as f:
        return dump_jsonl(f, records)


# ---------------------------------------------------------------- reading


def _binary_reason(head: bytes) -> str | None:
    """Why a file starting with ``head`` is not a text file, or None."""
    if head.startswith(GZIP_MAGIC):
        return "is gzip-compressed; decompress it first (gunzip FILE)"
    if b"\x00" in head:
        return "is a binary file, not UTF-8 text"
    return None


def _decode(raw: bytes, where: str, fix: str) -> str:
    try:
        return raw.decode("utf-8")
    except UnicodeDecodeError as e:
        raise CofineError(
            f"{where} is not UTF-8 text (byte 0x{raw[e.start]:02x} at column {e.start + 1}); "
            f"give a UTF-8 file, {fix}"
        ) from None


def _open_bytes(path: Path, what: str, fix: str) -> IO[bytes]:
    if not path.is_file():
        raise CofineError(f"{what} {path} does not exist or is not a file; {fix}")
    try:
        f = path.open("rb")
    except OSError as e:
        raise CofineError(f"cannot read {what} {path}: {e.strerror}; {fix}") from None
    reason = _binary_reason(f.read(4096))
    f.seek(0)
    if reason:
        f.close()
        raise CofineError(f"{what} {path} {reason}; {fix}")
    return f


def read_text(path: str | Path, what: str = "file", fix: str = "give a UTF-8 text file") -> str:
    """The UTF-8 text of ``path``; missing, unreadable, binary, gzip or non-UTF-8 files are CofineErrors."""
    path = Path(path)
    with _open_bytes(path, what, fix) as f:
        raw = f.read()
    return _decode(raw, f"{what} {path}", fix)


def read_json_object(path: str | Path, what: str = "JSON file", fix: str = "regenerate it") -> dict:
    """The JSON object in ``path`` (through :func:`read_text`); anything else is a CofineError."""
    text = read_text(path, what, fix)
    try:
        obj = json.loads(text)
    except json.JSONDecodeError as e:
        raise CofineError(f"{what} {path} is not valid JSON ({e.msg} at line {e.lineno}); {fix}") from None
    if not isinstance(obj, dict):
        raise CofineError(f"{what} {path} does not hold a JSON object; {fix}")
    return obj


def iter_jsonl(
    path: str | Path, fix: str = "regenerate it", what: str = "file"
) -> Iterator[tuple[int, Any]]:
    """(line number, parsed value) for each non-blank line; malformed JSON or non-UTF-8 bytes name
    file:line and ``fix``; a binary or gzip file is refused before the first line."""
    path = Path(path)
    with _open_bytes(path, what, fix) as f:
        for lineno, raw in enumerate(f, 1):
            line = _decode(raw, f"{path}:{lineno}", fix)
            if not line.strip():
                continue
            try:
                yield lineno, json.loads(line)
            except json.JSONDecodeError as e:
                raise CofineError(
                    f"{path}:{lineno} is not valid JSON ({e.msg}); the file is malformed or truncated, {fix}"
                ) from None


def check_unique_scenario(seen: dict[str, int], scenario_id: str, lineno: int, where: str, fix: str) -> None:
    """Refuse a scenario id met before (``seen``: id → first line), which would silently double D."""
    first = seen.setdefault(scenario_id, lineno)
    if first != lineno:
        raise CofineError(
            f"{where} repeats scenario {scenario_id!r} of line {first}; each scenario must appear once "
            f"(D would silently double), {fix}"
        )


def read_jsonl(path: str | Path, fix: str = "regenerate the file") -> list[dict]:
    """Read a JSON Lines file of objects, failing with the file and line number on malformed input."""
    path = Path(path)
    if not path.is_file():
        raise CofineError(f"{path} does not exist or is not a file; give the path of a JSON Lines file")
    out: list[dict] = []
    for lineno, rec in iter_jsonl(path, fix):
        if not isinstance(rec, dict):
            raise CofineError(f"{path}:{lineno} is not a JSON object; {fix}")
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
