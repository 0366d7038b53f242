"""Threads per process (``cofine.scoring.device``)."""

import os


def test_threads_per_process_splits_the_cores_between_parallel_subruns():
    from cofine.scoring.device import threads_per_process

    cores = len(os.sched_getaffinity(0))
    assert threads_per_process(None, 1) is None  # torch's default
    assert threads_per_process(3, 2) == 3  # runtime.threads wins
    assert threads_per_process(None, 2) == max(1, cores // 2)
    assert threads_per_process(None, 10 * cores) == 1
