"""Tasks in this process or in P spawned worker processes, one task per worker, with clean stops.

:func:`worker_pool` yields an executor with ``submit(fn, *args) -> Future``: for ``parallel`` = 1 it runs
``fn`` at once in this process (an exception propagates as in a plain loop); else each task runs in its
own spawned worker process (what a finished task held, a model and its activations, goes back to the OS).

Stopping it is quiet and leaves nothing behind (the experiment sweep's Ctrl-C/SIGTERM tests):

- workers start with SIGINT blocked: a terminal's Ctrl-C reaches the whole process group, and a worker
  it hit while still starting up printed a ``spawn_main`` traceback. The parent takes the Ctrl-C;
- in the parent, SIGTERM raises KeyboardInterrupt while the pool is up (main thread only);
- leaving the pool on an exception terminates the workers first and shuts the pool down only then
  (shutting down first raced with concurrent.futures' own thread: a TypeError traceback);
- a worker's SIGTERM first terminates the worker's own processes (e.g. a scenario-generation pool,
  which otherwise died on a broken pipe with a traceback each), then exits;
- a worker's tqdm lock is a thread lock: the default, a named semaphore, is left behind by a terminated
  worker and reported as leaked by multiprocessing's resource tracker (workers draw no bars).
"""

from __future__ import annotations

import contextlib
import signal
import threading
from collections.abc import Callable, Iterator
from concurrent.futures import Future
from typing import Any


@contextlib.contextmanager
def worker_pool(parallel: int, init: Callable[[], None] | None = None) -> Iterator[Any]:
    """An executor for ``parallel`` tasks at a time; ``init`` (picklable) runs first in every worker."""
    if parallel <= 1:
        yield _Inline()
        return
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor

    ctx = multiprocessing.get_context("spawn")  # fork after torch's thread pools can hang the child
    before = set(multiprocessing.active_children())
    pool = ProcessPoolExecutor(max_workers=parallel, mp_context=ctx, initializer=worker_start,
                               initargs=(init,), max_tasks_per_child=1)
    try:
        with _sigterm_as_interrupt():
            yield _Workers(pool)
    except BaseException:
        workers = [p for p in multiprocessing.active_children() if p not in before]
        for p in workers:
            p.terminate()
        for p in workers:
            p.join(timeout=10)
            if p.is_alive():
                p.kill()
                p.join(timeout=5)
        pool.shutdown(wait=True, cancel_futures=True)  # only now, so the pool's thread sees dead workers
        raise
    pool.shutdown(wait=True)


class _Inline:
    """One task at a time in this process, with the pool's ``submit``."""

    def submit(self, fn: Callable, *args: Any) -> Future:
        fut: Future = Future()
        fut.set_result(fn(*args))  # an exception propagates at once, as in a plain loop
        return fut


class _Workers:
    """The pool, whose workers start with SIGINT blocked (the mask is inherited by every worker the pool
    starts, also later ones)."""

    def __init__(self, pool: Any) -> None:
        self.pool = pool

    def submit(self, fn: Callable, *args: Any) -> Future:
        old = signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT})
        try:
            return self.pool.submit(fn, *args)
        finally:
            signal.pthread_sigmask(signal.SIG_SETMASK, old)


def worker_start(init: Callable[[], None] | None) -> None:
    """First in every worker process: the SIGTERM handler :func:`stop_worker`, tqdm's thread lock, ``init``."""
    from tqdm import tqdm

    signal.signal(signal.SIGTERM, stop_worker)
    tqdm.set_lock(threading.RLock())
    if init is not None:
        init()


def stop_worker(signum: int, frame: Any) -> None:
    """A worker's SIGTERM: terminate its own processes, then exit as the default action would, without
    unwinding into whatever was running."""
    import multiprocessing
    import os

    for child in multiprocessing.active_children():
        child.terminate()
    os._exit(128 + signum)


@contextlib.contextmanager
def _sigterm_as_interrupt() -> Iterator[None]:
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
