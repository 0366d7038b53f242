"""Test support for subprocess tests that must pass on a busy machine (Linux /proc).

- readiness from the process itself instead of sleeps: :func:`wait_until` a condition on it (its
  children, a file it writes, a line it prints), with a generous deadline that only guards a hang;
- time bounds on the process itself: :class:`Clock` measures the wall time since a mark minus the time the
  process (its main thread, whose end is the exit) spent runnable but waiting for a CPU
  (``/proc/PID/schedstat``), i.e. what it took running or waiting on its own (a lock, a join, a
  socket), not how long a loaded machine kept it off the CPU.
"""

from __future__ import annotations

import contextlib
import os
import signal
import subprocess
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

HANG_S = 600.0  # wall-clock guard against a hang: generous, so a starved machine never reaches it


def _stat_fields(pid: int) -> list[str]:
    """The fields of /proc/PID/stat after the command name (field 3, the state, first)."""
    return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()


def children(pid: int) -> list[int]:
    """The live (not zombie) child processes of ``pid``."""
    kids = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = _stat_fields(int(stat.parent.name))
        except (OSError, IndexError):
            continue  # gone meanwhile
        if int(fields[1]) == pid and fields[0] != "Z":
            kids.append(int(stat.parent.name))
    return kids


def alive(pid: int) -> bool:
    """Whether process ``pid`` exists and is not a zombie."""
    try:
        return _stat_fields(pid)[0] != "Z"
    except (OSError, IndexError):
        return False


def descendants(pid: int) -> set[int]:
    """Every live process below ``pid`` (children, theirs, ...), from /proc."""
    parent = {}
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = _stat_fields(int(stat.parent.name))
        except (OSError, IndexError):
            continue  # gone meanwhile
        if fields[0] != "Z":
            parent[int(stat.parent.name)] = int(fields[1])
    out, todo = set(), [pid]
    while todo:
        p = todo.pop()
        kids = [c for c, pp in parent.items() if pp == p]
        out.update(kids)
        todo.extend(kids)
    return out


def group_alive(pgid: int) -> bool:
    """Whether any process of process group ``pgid`` is left."""
    try:
        os.killpg(pgid, 0)
    except ProcessLookupError:
        return False
    return True


def cmdline(pid: int) -> str:
    """The command line of ``pid``, arguments joined by spaces; "" once it is gone."""
    try:
        return Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace").strip()
    except OSError:
        return ""


def cpu_seconds(pid: int) -> float:
    """CPU time (user + system) that process ``pid`` itself has used so far; 0.0 once it is gone."""
    try:
        fields = _stat_fields(pid)
    except (OSError, IndexError):
        return 0.0
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def run_delay(pid: int) -> float:
    """Seconds the main thread of ``pid`` has spent runnable but waiting for a CPU (0.0 where the kernel
    does not say: then a :class:`Clock` counts wall time)."""
    try:
        return int(Path(f"/proc/{pid}/schedstat").read_text().split()[1]) / 1e9
    except (OSError, IndexError, ValueError):
        return 0.0


def wait_until(condition: Callable[[], object], what: str, proc: subprocess.Popen | None = None,
               timeout: float = HANG_S, kill: bool = False) -> None:
    """Poll ``condition`` until it holds; an AssertionError naming ``what`` if ``proc`` ends first or after
    ``timeout`` s (a hang guard, not a bound). ``kill``: on that error, kill ``proc``'s session first."""
    deadline = time.monotonic() + timeout
    while not condition():
        failure = None
        if proc is not None and proc.poll() is not None:
            failure = f"the process exited (rc {proc.returncode}) before {what}"
        elif time.monotonic() > deadline:
            failure = f"{what} did not happen within {timeout:.0f} s"
        if failure:
            if kill and proc is not None:
                with contextlib.suppress(ProcessLookupError):
                    os.killpg(proc.pid, signal.SIGKILL)
            raise AssertionError(failure)
        time.sleep(0.05)


class Clock:
    """The time ``proc`` takes from :meth:`mark` (e.g. just before a signal is sent) to its exit, less the
    time it spent waiting for a CPU meanwhile."""

    def __init__(self, proc: subprocess.Popen):
        self.proc = proc
        self.mark()

    def mark(self) -> None:
        self.t0, self.delay0 = time.monotonic(), run_delay(self.proc.pid)

    def until_exit(self, what: str, timeout: float = HANG_S) -> float:
        """Wait for the exit (AssertionError naming ``what`` after ``timeout`` s of wall clock) and return
        the process's own seconds since the mark. The process is left for the caller to reap (``wait``,
        ``communicate``): its final schedstat is read while it is a zombie."""
        deadline = self.t0 + timeout
        while True:
            try:
                if os.waitid(os.P_PID, self.proc.pid, os.WEXITED | os.WNOWAIT | os.WNOHANG) is not None:
                    break
            except ChildProcessError:  # already reaped (Popen.poll): its schedstat is gone, count it all
                return time.monotonic() - self.t0
            if time.monotonic() > deadline:
                raise AssertionError(f"{what}: still running {timeout:.0f} s later")
            time.sleep(0.02)
        wall = time.monotonic() - self.t0
        return max(0.0, wall - (run_delay(self.proc.pid) - self.delay0))


@dataclass
class Stopped:
    """What :func:`stop_when_ready` saw: the exit code, all of stderr, the process's own seconds from the
    signal to its exit (:class:`Clock`), and the processes still alive some seconds after it."""

    rc: int
    err: str
    stopped_in: float
    left: set[int] = field(default_factory=set)


def stop_when_ready(cmd: list[str], needle: str, how: str, ready: Callable[[subprocess.Popen], object],
                    what: str, grace: float = 30.0) -> Stopped:
    """Start ``cmd`` in its own session (one OpenMP thread), and once a stderr line holds ``needle`` and
    ``ready(proc)`` holds (``what`` names it in a hang), stop it: ``how`` starting with "SIGTERM" sends
    SIGTERM to the main process, anything else SIGINT to its process group (a terminal's Ctrl-C).

    ``left`` holds the processes that were below it at the signal, and its own pid while any process of
    its session remains, that are still alive ``grace`` s after its exit. Whatever is left is killed."""
    proc = subprocess.Popen(cmd, stderr=subprocess.PIPE, text=True, start_new_session=True,
                            env={**os.environ, "OMP_NUM_THREADS": "1"})
    seen: list[str] = []
    rest: list[str] = []
    reader = threading.Thread(target=lambda: rest.extend(proc.stderr), daemon=True)
    try:
        for line in proc.stderr:
            seen.append(line)
            if needle in line:
                break
        else:
            raise AssertionError(f"{cmd[3:5]} ended before {needle!r}:\n{''.join(seen)}")
        reader.start()  # the rest of stderr: it ends when every process of the session has closed it
        wait_until(lambda: ready(proc), what, proc)
        below = descendants(proc.pid)
        clock = Clock(proc)
        if how.startswith("SIGTERM"):
            proc.send_signal(signal.SIGTERM)
        else:
            os.killpg(proc.pid, signal.SIGINT)
        stopped_in = clock.until_exit(f"{cmd[3:5]} after {how}")
        rc = proc.wait()
        deadline = time.monotonic() + grace
        while (group_alive(proc.pid) or any(alive(p) for p in below)) and time.monotonic() < deadline:
            time.sleep(0.25)
        left = {p for p in below if alive(p)} | ({proc.pid} if group_alive(proc.pid) else set())
    finally:
        with contextlib.suppress(ProcessLookupError):
            os.killpg(proc.pid, signal.SIGKILL)  # what is left, so that stderr ends
        if reader.is_alive():
            reader.join(timeout=30)
    return Stopped(rc, "".join(seen + rest), stopped_in, left)


def interrupt(proc: subprocess.Popen, sig: int = signal.SIGTERM) -> str:
    """Send ``sig`` to ``proc`` (started with ``stderr=PIPE, text=True, start_new_session=True``) and return
    its stderr once it exits; if it has not exited when this returns by an error, its session is killed.
    It must exit 130 with the one line "cofine: interrupted"."""
    try:
        proc.send_signal(sig)
        _, err = proc.communicate(timeout=HANG_S)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    assert proc.returncode == 130, (proc.returncode, err)
    assert err.strip().splitlines() == ["cofine: interrupted"], err
    return err
