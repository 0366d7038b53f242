"""cofine.workers: tasks inline or one per spawned worker; leaving on an exception stops the workers at once.
(The quiet Ctrl-C/SIGTERM stops of a whole sweep are the subprocess tests in tests/experiments.)"""

from __future__ import annotations

import multiprocessing
import os
import signal
import threading
import time

import pytest

from cofine import workers
from cofine.workers import worker_pool

INITED = []


def _init() -> None:
    INITED.append(os.getpid())


def _where() -> tuple[int, list[int]]:
    return os.getpid(), list(INITED)


def _sleep(s: float) -> float:
    time.sleep(s)
    return s


def test_one_at_a_time_runs_in_this_process_and_raises_at_once():
    with worker_pool(1, _init) as pool:
        assert pool.submit(_where).result() == (os.getpid(), [])  # inline: no worker, no init
        with pytest.raises(ZeroDivisionError):
            pool.submit(divmod, 1, 0)


def test_each_task_runs_in_its_own_worker_after_init():
    with worker_pool(2, _init) as pool:
        results = [f.result(timeout=120) for f in [pool.submit(_where) for _ in range(3)]]
    pids = [pid for pid, _ in results]
    assert os.getpid() not in pids and len(set(pids)) == 3  # max_tasks_per_child=1
    assert all(inited == [pid] for pid, inited in results)  # init ran first, in that worker
    assert not multiprocessing.active_children()


def test_leaving_on_an_exception_terminates_the_running_workers():
    with pytest.raises(KeyboardInterrupt), worker_pool(2) as pool:
        fut = pool.submit(_sleep, 60)
        while not multiprocessing.active_children():
            time.sleep(0.05)
        t = time.monotonic()  # the stop alone, not the start of the pool and its worker
        raise KeyboardInterrupt
    assert time.monotonic() - t < 30 and not multiprocessing.active_children()
    assert fut.done()


def test_a_worker_takes_a_thread_lock_for_tqdm_then_runs_init(monkeypatch):
    """tqdm's default lock is a named semaphore: a worker terminated on Ctrl-C/SIGTERM left it behind and
    the resource tracker printed 'leaked semaphore objects'. Workers draw no bars, so a thread lock serves."""
    from tqdm import tqdm

    monkeypatch.setattr(tqdm, "_lock", None, raising=False)  # this process's lock is restored afterwards
    ran = []
    old = signal.getsignal(signal.SIGTERM)
    try:
        workers.worker_start(lambda: ran.append(True))
        assert signal.getsignal(signal.SIGTERM) is workers.stop_worker  # stops the worker's own processes first
    finally:
        signal.signal(signal.SIGTERM, old)  # pytest's own handling of SIGTERM
    assert isinstance(tqdm.get_lock(), type(threading.RLock())) and ran == [True]
