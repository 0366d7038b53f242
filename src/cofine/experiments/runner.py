"""Resumable execution of a sub-run plan: done-markers, reuse, progress with ETA, disk-full errors.

Each finished sub-run writes ``<out>/done/<kind>-<name>.json`` atomically (its spec, elapsed seconds
and a summary). A sub-run with a marker is reused and never re-run or overwritten; one without a marker
is (re)started, and the stage itself resumes what it left on disk (e.g. the training checkpoint).
"""

from __future__ import annotations

import contextlib
import errno
import json
import signal
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from cofine.errors import CofineError
from cofine.experiments.plan import SubRun
from cofine.io import atomic_write_json

Execute = Callable[[SubRun, Path], dict]


def marker_path(out: Path, sr: SubRun) -> Path:
    return out / "done" / f"{sr.kind}-{sr.name}.json"


def read_marker(out: Path, sr: SubRun) -> dict | None:
    """The done-marker of ``sr`` or None; a marker written for another spec is an error (never re-run)."""
    p = marker_path(out, sr)
    if not p.is_file():
        return None
    try:
        m = json.loads(p.read_text(encoding="utf-8"))
    except (OSError, json.JSONDecodeError):
        raise CofineError(
            f"done-marker {p} is unreadable; delete it to re-run sub-run {sr.key} (its outputs are kept)"
        ) from None
    if _jsonable(m.get("spec")) != _jsonable(sr.spec):
        raise CofineError(
            f"sub-run {sr.key} in {out} finished with a different spec than planned now; "
            f"use a new --out (finished sub-runs are never overwritten)"
        )
    return m


def _jsonable(x: Any) -> Any:
    return json.loads(json.dumps(x, sort_keys=True))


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


def _hms(s: float) -> str:
    s = int(max(0, round(s)))
    return f"{s // 3600}:{s % 3600 // 60:02d}:{s % 60:02d}"


class Progress:
    """Sweep-level progress: which sub-run i/N, elapsed, ETA from a-priori costs rescaled by speed."""

    def __init__(
        self, subruns: list[SubRun], out: Path, stream: Any = None, parallel: int = 1, gain: float | None = None
    ) -> None:
        self.subs = subruns
        self.parallel = max(1, parallel)
        # speed-up of P sub-runs at a time over one, for a-priori (single-process) estimates not yet rescaled
        self.gain = min(float(gain), self.parallel) if gain else float(self.parallel)
        self.out = out
        self.t0 = time.monotonic()
        self.est_done: dict[str, float] = {}  # per kind: a-priori seconds of sub-runs run this session
        self.real_done: dict[str, float] = {}  # per kind: their measured seconds
        self.running: dict[str, float] = {}  # key -> monotonic start time of the sub-runs running now
        self.stream = stream if stream is not None else sys.stderr

    def record(self, sr: SubRun, elapsed: float) -> None:
        self.est_done[sr.kind] = self.est_done.get(sr.kind, 0.0) + sr.est_s
        self.real_done[sr.kind] = self.real_done.get(sr.kind, 0.0) + elapsed
        self.running.pop(sr.key, None)

    def eta(self) -> float:
        """Cost of every sub-run not finished yet (a running one: less the time it has run), a-priori
        costs rescaled per kind by measured/estimated time (kinds not yet run: by the overall ratio once
        >= 30 s of estimated work ran, else as estimated). Measured-pace costs are divided by the sub-runs
        run at a time (each ran at its own, slower, pace), a-priori ones by the parallel gain."""
        est, real = sum(self.est_done.values()), sum(self.real_done.values())
        overall = real / est if est >= 30.0 else None  # a few seconds of data say little about training
        now, total = time.monotonic(), 0.0
        for s in self.subs:
            if marker_path(self.out, s).is_file():
                continue
            e = self.est_done.get(s.kind, 0.0)
            ratio = self.real_done[s.kind] / e if e > 0 else overall
            cost = s.est_s * ratio / self.parallel if ratio is not None else s.est_s / self.gain
            left = cost - (now - self.running[s.key]) / self.parallel if s.key in self.running else cost
            total += max(0.0, left)
        return total

    def say(self, msg: str) -> None:
        print(msg, file=self.stream, flush=True)

    def line(self, i: int, sr: SubRun, what: str, started: bool = False) -> str:
        """``[i/N] kind name: what (elapsed, ETA)``; ``started`` marks ``sr`` as running from now."""
        n = len(self.subs)
        el = time.monotonic() - self.t0
        if started:
            self.running[sr.key] = time.monotonic()
        eta = self.eta()
        return f"[{i:>{len(str(n))}}/{n}] {sr.kind} {sr.name}: {what} (elapsed {_hms(el)}, ETA {_hms(eta)})"


def run_one(execute: Execute, sr: SubRun, out: Path) -> dict:
    """Execute ``sr`` and write its done-marker; a full disk becomes a DiskFullError naming the fix.

    Runs in the sweep's process or in a worker process (parallel sweeps), so the marker of a finished
    sub-run is on disk as soon as it finishes, whatever happens to the others.
    """
    t = time.monotonic()
    try:
        summary = execute(sr, out)
        elapsed = time.monotonic() - t
        m = {"key": sr.key, "spec": sr.spec, "meta": sr.meta, "elapsed_s": elapsed, "summary": summary}
        atomic_write_json(marker_path(out, sr), _jsonable(m))
    except BaseException as e:
        if is_disk_full(e) and not isinstance(e, DiskFullError):
            raise DiskFullError(
                f"disk full while running sub-run {sr.key} in {out}: free space on that disk and run the "
                f"same command again (finished sub-runs are kept and reused, {sr.key} resumes)"
            ) from e
        raise
    return m


def run_plan(
    subruns: list[SubRun],
    out: Path,
    execute: Execute,
    progress: bool = True,
    parallel: int = 1,
    worker_init: Callable[[], None] | None = None,
    gain: float | None = None,
) -> dict[str, dict]:
    """Run every sub-run not yet done; returns {key: marker + {"ran": bool}} for all of them.

    ``gain``: the measured speed-up of ``parallel`` sub-runs at a time over one (for the ETA until the
    first sub-runs have been timed; None = ``parallel``).

    ``parallel`` = 1: in order, in this process. ``parallel`` = P > 1: up to P sub-runs at a time, each
    in a worker process (``worker_init`` runs first in each, e.g. to set torch threads), a sub-run
    starting as soon as its dependencies are done (plan order otherwise). On an error no new sub-run
    starts, the running ones finish (their markers are kept), then the first error is raised. A
    disk-full error names the sub-run and the fix; the interrupted one resumes when the same command
    is run again.
    """
    prog = Progress(subruns, out, stream=None if progress else _Null(), parallel=parallel, gain=gain)
    markers: dict[str, dict] = {}
    todo: list[tuple[int, SubRun]] = []
    for i, sr in enumerate(subruns, 1):
        m = read_marker(out, sr)
        if m is not None:
            markers[sr.key] = {**m, "ran": False}
            prog.say(prog.line(i, sr, "done earlier, reused"))
        else:
            todo.append((i, sr))
    if parallel <= 1:
        for i, sr in todo:
            missing = [d for d in sr.deps if d not in markers]
            if missing:
                raise CofineError(
                    f"sub-run {sr.key} needs {', '.join(missing)} first; the plan is out of order"
                )
            prog.say(prog.line(i, sr, "started", started=True))
            m = run_one(execute, sr, out)
            _finished(prog, markers, i, sr, m)
    elif todo:
        _run_parallel(todo, out, execute, parallel, worker_init, prog, markers)
    prog.say(f"all {len(subruns)} sub-runs done (elapsed {_hms(time.monotonic() - prog.t0)})")
    return markers


def _finished(prog: Progress, markers: dict, i: int, sr: SubRun, m: dict) -> None:
    markers[sr.key] = {**m, "ran": True}
    prog.record(sr, m["elapsed_s"])
    prog.say(prog.line(i, sr, f"finished in {_hms(m['elapsed_s'])}"))


def _run_parallel(todo, out, execute, parallel, worker_init, prog, markers) -> None:
    """Schedule ``todo`` on ``parallel`` spawned worker processes, respecting ``deps``.

    A KeyboardInterrupt or SIGTERM of this process stops the workers at once (the interrupted sub-runs
    resume next time); a worker that dies (killed, out of memory) becomes a CofineError naming the
    sub-runs that were running.
    """
    import multiprocessing
    from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
    from concurrent.futures.process import BrokenProcessPool

    keys = {sr.key for _, sr in todo} | set(markers)
    for _, sr in todo:
        missing = [d for d in sr.deps if d not in keys]
        if missing:
            raise CofineError(f"sub-run {sr.key} needs {', '.join(missing)}, which the plan does not hold")
    pending = list(todo)
    running: dict = {}
    error: BaseException | None = None
    ctx = multiprocessing.get_context("spawn")  # fork after torch's thread pools can hang the child
    # one sub-run per worker process: what a finished sub-run held (model, cached activations, the
    # allocator's fragmented heap; 7.5 GB per worker seen in the cpu preset) goes back to the OS
    pool = ProcessPoolExecutor(max_workers=parallel, mp_context=ctx, initializer=worker_init, max_tasks_per_child=1)
    try:
        with _sigterm_as_interrupt():
            while pending or running:
                while error is None and len(running) < parallel:
                    ready = next(((i, sr) for i, sr in pending if all(d in markers for d in sr.deps)), None)
                    if ready is None:
                        break
                    pending.remove(ready)
                    prog.say(prog.line(ready[0], ready[1], "started", started=True))
                    running[pool.submit(run_one, execute, ready[1], out)] = ready  # may raise BrokenProcessPool
                if not running:
                    break
                finished, _ = wait(running, return_when=FIRST_COMPLETED)
                for fut in finished:
                    i, sr = running[fut]
                    try:
                        m = fut.result()
                    except BrokenProcessPool:
                        raise  # ``fut`` stays in ``running``: it is named below
                    except Exception as e:
                        prog.say(prog.line(i, sr, f"failed: {e}"))
                        error = error or e
                    else:
                        _finished(prog, markers, i, sr, m)
                    del running[fut]
    except BrokenProcessPool:
        _stop_workers(pool)
        raise _dead_worker_error(running, prog, markers) from None
    except BaseException:
        _stop_workers(pool)
        raise
    pool.shutdown(wait=True)
    if error is not None:
        raise error
    if pending:
        raise CofineError(
            f"sub-runs {', '.join(sr.key for _, sr in pending)} wait on each other (a cycle in the plan's deps)"
        )


def _dead_worker_error(running: dict, prog: Progress, markers: dict) -> CofineError:
    """The error for a broken pool: sub-runs that had finished are recorded, the others are named.

    The break can surface at ``submit`` or at any future's ``result``, in whatever order the pool
    reports it, so the lost sub-runs are taken from every future still held.
    """
    lost = []
    for fut, (i, sr) in running.items():
        if fut.done() and not fut.cancelled() and fut.exception() is None:
            _finished(prog, markers, i, sr, fut.result())
        else:
            lost.append(sr.key)
    return CofineError(
        f"a worker process died while running {', '.join(lost) or 'a sub-run'} (killed or out of memory?); "
        "run the same command again to resume (finished sub-runs are kept), with runtime.parallel=1 if "
        "memory is short"
    )


def _stop_workers(pool) -> None:
    """Cancel what has not started and terminate the running workers (no public API terminates them)."""
    procs = list(getattr(pool, "_processes", {}).values())
    pool.shutdown(wait=False, cancel_futures=True)
    for p in procs:
        if p.is_alive():
            p.terminate()
    for p in procs:
        p.join(timeout=10)


@contextlib.contextmanager
def _sigterm_as_interrupt():
    """While active (main thread only), SIGTERM raises KeyboardInterrupt so the workers get stopped."""

    def _raise(signum, frame):
        raise KeyboardInterrupt

    if threading.current_thread() is not threading.main_thread():
        yield
        return
    old = signal.signal(signal.SIGTERM, _raise)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, old)


class _Null:
    def write(self, _s: str) -> int:
        return 0

    def flush(self) -> None:
        pass
