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
import math
import os
import platform
import re
import stat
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


def _kind_of(mode: int) -> str:
    return ("a FIFO (named pipe)" if stat.S_ISFIFO(mode) else "a character device" if stat.S_ISCHR(mode)
            else "a block device" if stat.S_ISBLK(mode) else "a socket" if stat.S_ISSOCK(mode)
            else "a directory" if stat.S_ISDIR(mode) else "not a regular file")


def check_not_special(path: str | Path, flag: str = "--out") -> None:
    """Refuse an output path that exists and is not a regular file (through links): writing to a FIFO
    blocks forever, a device or socket is no file to replace."""
    try:
        mode = os.stat(path).st_mode
    except OSError:
        return  # absent (or a dangling link): nothing to check yet
    if not stat.S_ISREG(mode) and not stat.S_ISDIR(mode):
        raise CofineError(f"{flag} {path} is {_kind_of(mode)}, not a regular file; give the path of a file to write")


def open_regular(path: str | Path, flags: int, what: str, fix: str, mode: int = 0o644) -> int:
    """``os.open`` of a file cofine appends to or creates at a fixed name, without blocking or following
    links: a FIFO (which would block the open forever), a device, a socket or a symbolic link at ``path``
    is a CofineError naming ``what`` and ``fix``; returns a blocking descriptor of a regular file."""
    try:
        fd = os.open(path, flags | os.O_NOFOLLOW | os.O_NONBLOCK | os.O_CLOEXEC, mode)
    except OSError as e:
        if e.errno == errno.ELOOP:
            raise CofineError(f"{what} {path} is a symbolic link, which cofine does not follow; {fix}") from None
        if e.errno == errno.ENXIO:  # a FIFO that no process reads
            raise CofineError(f"{what} {path} is a FIFO (named pipe), not a regular file; {fix}") from None
        raise CofineError(f"cannot write {what} {path}: {e.strerror}; {fix}") from None
    st = os.fstat(fd)
    if not stat.S_ISREG(st.st_mode):
        os.close(fd)
        raise CofineError(f"{what} {path} is {_kind_of(st.st_mode)}, not a regular file; {fix}")
    os.set_blocking(fd, True)
    return fd


def check_output_file(
    path: str | Path, flag: str = "--out", overwrite: bool = False, inputs: Iterable[str | Path | None] = ()
) -> Path:
    """Fail before any work if output file ``path`` is a directory, is one of the command's ``inputs``,
    exists (without overwrite) or cannot be created; returns it as a Path."""
    out = Path(path)
    if out.is_dir():
        raise CofineError(f"{flag} {out} is a directory; give the path of a file to write")
    check_not_special(out, flag)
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
    check_not_special(path, "output")  # renaming over a FIFO or device would replace it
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


def to_json(obj: Any, where: str | Path = "output", **kw: Any) -> str:
    """``json.dumps`` that never writes NaN or Infinity (which are not JSON and which every cofine reader
    refuses): such a value is a CofineError naming ``where``, raised before anything is written."""
    try:
        return json.dumps(obj, allow_nan=False, **kw)
    except ValueError as e:
        raise CofineError(f"cannot write {where}: {e} (a value is NaN or Infinity, which JSON cannot hold)") from None


def atomic_write_json(path: str | Path, obj: Any, overwrite: bool = True) -> None:
    atomic_write_text(path, to_json(obj, path, indent=2, sort_keys=True) + "\n", overwrite=overwrite)


def dump_jsonl(f: IO[str], records: Iterable[dict]) -> int:
    """Write records as JSON Lines to an open text file; returns the number written."""
    n = 0
    for rec in records:
        f.write(to_json(rec, getattr(f, "name", "output"), separators=(",", ":"), sort_keys=False) + "\n")
        n += 1
    return n


def write_jsonl(path: str | Path, records: Iterable[dict], overwrite: bool = True) -> int:
    """Write records as JSON Lines atomically; returns the number written."""
    with atomic_open(path, "w", overwrite=overwrite) as f:
        return dump_jsonl(f, records)


# ---------------------------------------------------------------- reading

# The limits of the one JSON parser (:func:`parse_json`), stated in docs/contracts.md.
MAX_INT_DIGITS = 100  # an integer longer than this is refused (Python itself refuses 4,300+ with ValueError)
MAX_LINE_BYTES = 64 << 20  # a JSON Lines line (or a JSON file) larger than this is refused, not buffered
# nesting deeper than Python's recursion limit (about 1,000 levels) is refused, never a RecursionError
_SURROGATE_ESCAPE = re.compile(r"\\u[dD][89a-fA-F][0-9a-fA-F]{2}")


class JSONRefused(CofineError):
    """Whole JSON that no cofine writer makes (NaN, a key twice, too deep, ...): damage or tampering, never
    a line torn by a kill, so readers that drop a torn last line still refuse it."""


class _Refused(ValueError):
    """A value the parser refuses; ``pattern`` finds it in the text (for the line number)."""

    def __init__(self, reason: str, pattern: str) -> None:
        super().__init__(reason)
        self.reason, self.pattern = reason, pattern


def _refuse_constant(name: str) -> Any:
    raise _Refused(f"{name} is not a number JSON allows (only finite numbers)", r"(?<![\w\"])" + re.escape(name))


def _parse_int(s: str) -> int:
    if len(s.lstrip("-")) > MAX_INT_DIGITS:
        raise _Refused(f"an integer of {len(s.lstrip('-'))} digits (at most {MAX_INT_DIGITS})", rf"\d{{{MAX_INT_DIGITS}}}")
    return int(s)


def _parse_float(s: str) -> float:
    v = float(s)
    if not math.isfinite(v):
        raise _Refused(f"the number {s[:24]}{'...' if len(s) > 24 else ''} is too large (not a finite float)",
                       re.escape(s[:24]))
    return v


def _object(pairs: list[tuple[str, Any]]) -> dict:
    out: dict = {}
    for k, v in pairs:
        if k in out:
            raise _Refused(f"key {k!r} appears twice in one object (which value is meant?)",
                           re.escape(json.dumps(k)) + r"\s*:")
        out[k] = v
    return out


_DECODER = json.JSONDecoder(object_pairs_hook=_object, parse_int=_parse_int, parse_float=_parse_float,
                            parse_constant=_refuse_constant)


def _line_of(text: str, pattern: str, nth: int = 1) -> int | None:
    """The line of ``pattern``'s ``nth`` match in ``text`` (the second for a repeated key), or None."""
    for i, m in enumerate(re.finditer(pattern, text), 1):
        if i >= nth:
            return text.count("\n", 0, m.start()) + 1
    return None


def _lone_surrogate(obj: Any) -> str | None:
    """The first string in ``obj`` (keys included) holding a lone UTF-16 surrogate, or None."""
    stack = [obj]
    while stack:
        x = stack.pop()
        if isinstance(x, str):
            try:
                x.encode("utf-8")
            except UnicodeEncodeError:
                return x
        elif isinstance(x, dict):
            stack.extend(x.keys())
            stack.extend(x.values())
        elif isinstance(x, list):
            stack.extend(x)
    return None


def parse_json(text: str, where: str, fix: str, jsonl: bool = False) -> Any:
    """Parse one JSON text with cofine's limits: NaN/Infinity, a number that overflows a float, an integer
    of more than MAX_INT_DIGITS digits, a key twice in one object, a lone surrogate (``"\\ud800"``, which
    no UTF-8 file can hold) and nesting deeper than the recursion limit are each a CofineError naming
    ``where`` (file:line for a JSON Lines line, the file and its line otherwise) and ``fix``; so is
    malformed JSON. Every cofine reader of JSON goes through this function."""
    at = "" if jsonl else " at line {}"
    try:
        obj = _DECODER.decode(text)
    except json.JSONDecodeError as e:
        if jsonl:
            raise CofineError(f"{where} is not valid JSON ({e.msg}); the file is malformed or truncated, {fix}") from None
        raise CofineError(f"{where} is not valid JSON ({e.msg} at line {e.lineno}); {fix}") from None
    except RecursionError:
        raise JSONRefused(f"{where} is nested too deeply (more levels of [ or {{ than the "
                          f"recursion limit, about {sys.getrecursionlimit()}); "
                          f"{fix}") from None
    except _Refused as e:
        line = None if jsonl else _line_of(text, e.pattern, 2 if "appears twice" in e.reason else 1)
        raise JSONRefused(f"{where}{at.format(line) if line else ''} is refused: {e.reason}; {fix}") from None
    except ValueError as e:  # any other limit of Python's own number parsing
        raise JSONRefused(f"{where} is refused: {e}; {fix}") from None
    if _SURROGATE_ESCAPE.search(text):
        bad = _lone_surrogate(obj)
        if bad is not None:
            line = None if jsonl else _line_of(text, _SURROGATE_ESCAPE.pattern)
            raise JSONRefused(f"{where}{at.format(line) if line else ''} is refused: the string {bad[:40]!r} holds a "
                              f"lone UTF-16 surrogate (an escape like \\ud800 without its pair), which is not text; {fix}")
    return obj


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


UTF8_BOM = "\ufeff"


def _no_bom(text: str, where: str, fix: str) -> None:
    """A JSON text must not start with a byte-order mark (RFC 8259 §8.1), which some editors write."""
    if text.startswith(UTF8_BOM):
        raise CofineError(f"{where} starts with a UTF-8 byte-order mark (BOM, an editor's \"UTF-8 with BOM\"), "
                          f"which JSON must not hold; save it as plain UTF-8, or {fix}")


def read_json_object(path: str | Path, what: str = "JSON file", fix: str = "regenerate it") -> dict:
    """The JSON object in ``path`` (through :func:`read_text`); anything else is a CofineError."""
    text = read_text(path, what, fix)
    _no_bom(text, f"{what} {path}", fix)
    obj = parse_json(text, f"{what} {path}", fix)
    if not isinstance(obj, dict):
        raise CofineError(f"{what} {path} does not hold a JSON object; {fix}")
    return obj


def iter_jsonl(
    path: str | Path, fix: str = "regenerate it", what: str = "file", digest: Any = None
) -> Iterator[tuple[int, Any]]:
    """(line number, parsed value) for each non-blank line; malformed JSON or non-UTF-8 bytes name
    file:line and ``fix``; a binary or gzip file is refused before the first line. ``digest`` (a hashlib
    object) is updated with every byte as it is read: the hash of what was parsed, not of the file later."""
    path = Path(path)
    with _open_bytes(path, what, fix) as f:
        for lineno, raw in enumerate(iter(lambda: f.readline(MAX_LINE_BYTES + 1), b""), 1):
            if digest is not None:
                digest.update(raw)
            if len(raw) > MAX_LINE_BYTES:
                raise CofineError(f"{path}:{lineno} is longer than {MAX_LINE_BYTES >> 20} MiB, the most one line "
                                  f"may hold; {fix}")
            line = _decode(raw, f"{path}:{lineno}", fix)
            if lineno == 1:
                _no_bom(line, str(path), fix)
            if not line.strip():
                continue
            yield lineno, parse_json(line, f"{path}:{lineno}", fix, jsonl=True)


def check_unique_scenario(seen: dict[str, int], scenario_id: str, lineno: int, where: str, fix: str) -> None:
    """Refuse a scenario id met before (``seen``: id → first line), which would silently double D."""
    first = seen.setdefault(scenario_id, lineno)
    if first != lineno:
        raise CofineError(
            f"{where} repeats scenario {scenario_id!r} of line {first}; each scenario must appear once "
            f"(D would silently double), {fix}"
        )


def read_jsonl(path: str | Path, fix: str = "regenerate the file", digest: Any = None) -> list[dict]:
    """Read a JSON Lines file of objects, failing with the file and line number on malformed input.
    ``digest`` (a hashlib object) receives the bytes as read (:func:`iter_jsonl`)."""
    path = Path(path)
    if not path.is_file():
        raise CofineError(f"{path} does not exist or is not a file; give the path of a JSON Lines file")
    out: list[dict] = []
    for lineno, rec in iter_jsonl(path, fix, digest=digest):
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


def cache_root() -> Path:
    """cofine's cache folder (the converted embedded model, TextWorld games): ``$COFINE_CACHE`` if set,
    else ``~/.cache/cofine``."""
    env = os.environ.get("COFINE_CACHE")
    return Path(env).expanduser() if env else Path.home() / ".cache" / "cofine"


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
