"""Run-folder locks (issue 11): a second writer is refused naming the holder; a dead holder's lock is
taken over; train, score, experiment and plan all lock through cofine.locks."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

from cofine.cli.main import main
from cofine.errors import CofineError
from cofine.locks import LOCK_NAME, acquire, dir_lock_path, file_lock_path, hold, lock_run_dir, release

HOLD = """
import sys, time
from cofine.locks import acquire
acquire(sys.argv[1], "test")
print("locked", flush=True)
time.sleep(60)
"""


@pytest.fixture
def holder():
    """Start a separate process that holds lock file PATH; yields a starter, kills the processes after."""
    procs: list[subprocess.Popen] = []

    def start(lock_path: Path) -> subprocess.Popen:
        p = subprocess.Popen([sys.executable, "-c", HOLD, str(lock_path)], stdout=subprocess.PIPE, text=True)
        procs.append(p)
        assert p.stdout.readline().strip() == "locked"
        return p

    yield start
    for p in procs:
        p.kill()
        p.wait()


def test_second_writer_is_refused_naming_the_holder(tmp_path, holder):
    proc = holder(dir_lock_path(tmp_path / "run"))
    with pytest.raises(CofineError) as e:
        lock_run_dir(tmp_path / "run")
    msg = str(e.value)
    assert f"run folder {tmp_path / 'run'} is in use" in msg
    assert f"pid {proc.pid} on host {socket.gethostname()} since 20" in msg and "choose another --out" in msg


def test_lock_of_a_killed_process_is_taken_over(tmp_path, holder):
    lock_path = dir_lock_path(tmp_path)
    proc = holder(lock_path)
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    assert lock_path.exists() and str(proc.pid) in lock_path.read_text()  # the stale file stays
    lock = acquire(lock_path, "run folder")
    assert f'"pid": {os.getpid()}' in lock_path.read_text()
    release(lock)
    assert not lock_path.exists()


def test_reentrant_in_one_process_and_released_at_the_end(tmp_path):
    p = file_lock_path(tmp_path / "out.json")
    assert p.name == ".out.json.lock"
    with hold(p, "output") as a:
        with hold(p, "output") as b:
            assert a is b and p.exists()
        assert p.exists()
    assert not p.exists()


def test_lock_in_an_unwritable_place_is_a_clear_error(tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("")
    with pytest.raises(CofineError, match="cannot create"):
        lock_run_dir(blocker / "run")


def test_secondary_ranks_do_not_lock(tmp_path, holder, monkeypatch):
    holder(dir_lock_path(tmp_path))
    monkeypatch.setenv("RANK", "1")
    release(lock_run_dir(tmp_path))  # rank 0 (the holder here) owns the folder


def test_train_run_folder_is_locked(tmp_path, holder):
    from cofine.training.checkpoint import prepare_run_dir

    holder(dir_lock_path(tmp_path / "run"))
    with pytest.raises(CofineError, match="in use by another cofine process"):
        prepare_run_dir(tmp_path / "run", {}, {}, resume=False, overwrite=True)
    assert sorted(p.name for p in (tmp_path / "run").iterdir()) == [LOCK_NAME]


def test_experiment_folder_is_locked(tmp_path, holder):
    from cofine.experiments import load_experiment_config
    from cofine.experiments.pipeline import prepare_out

    holder(dir_lock_path(tmp_path / "exp"))
    with pytest.raises(CofineError, match="experiment folder .* is in use"):
        prepare_out(load_experiment_config("smoke", []), tmp_path / "exp", "tiny:0")
    assert sorted(p.name for p in (tmp_path / "exp").iterdir()) == [LOCK_NAME]


def test_score_output_is_locked(tmp_path, holder, capsys):
    from cofine.envs import generate_dataset
    from cofine.io import write_jsonl

    data = tmp_path / "d.jsonl"
    write_jsonl(data, generate_dataset("minicity", "val", 2, workers=1, progress=False)[0])
    out = tmp_path / "s.jsonl"
    holder(file_lock_path(out))
    assert main(["score", str(data), "--out", str(out), "--model", "tiny", "--no-progress"]) == 2
    assert "output " + str(out) + " is in use" in capsys.readouterr().err
    assert not out.exists()


def test_plan_out_is_locked(tmp_path, holder):
    import argparse

    from cofine.cli.plan_checks import check_plan_args

    out = tmp_path / "plan.json"
    args = argparse.Namespace(seed=0, n=2, gif=None, out=str(out), overwrite=False)
    holder(file_lock_path(out))
    with pytest.raises(CofineError, match="is in use"):
        check_plan_args(args)


def test_two_concurrent_generates_one_is_refused(tmp_path):
    """End to end, two processes: the second `data generate` into the same file is refused at once."""
    out = tmp_path / "d.jsonl"
    cmd = [sys.executable, "-m", "cofine.cli.main", "data", "generate", "--distribution", "babyai",
           "--split", "val", "--n", "3000", "--workers", "1", "--no-progress", "--out", str(out)]  # fmt: skip
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    first = subprocess.Popen(cmd, env=env, stderr=subprocess.PIPE, text=True)
    try:
        lock = file_lock_path(out)
        for _ in range(200):
            if lock.exists() and lock.read_text():
                break
            time.sleep(0.05)
        second = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=60)
        assert second.returncode == 2, second.stderr
        assert f"is in use by another cofine process: pid {first.pid}" in second.stderr
    finally:
        first.send_signal(signal.SIGINT)
        first.wait(timeout=30)
    assert not out.exists()
