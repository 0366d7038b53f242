"""Run-folder locks: a second writer is refused naming the holder; a dead holder's lock is
taken over; train, score, experiment and plan all lock through cofine.locks."""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
from pathlib import Path

import pytest

from cofine.cli.main import main
from cofine.errors import CofineError
from cofine.locks import LOCK_NAME, acquire, dir_lock_path, file_lock_path, hold, lock_run_dir, release
from proctools import HANG_S, Clock, wait_until

HOLD = """
import sys, time
from cofine.locks import acquire
acquire(sys.argv[1], "test")
print("locked", flush=True)
time.sleep(3600)  # held until the test kills it, however slowly the test gets to its check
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


def _holder_pid(lock_path: Path) -> int | None:
    try:
        return json.loads(lock_path.read_text())["pid"]
    except (OSError, ValueError, KeyError):
        return None  # not there yet, or not written yet


def test_two_concurrent_generates_one_is_refused(tmp_path):
    """End to end, two processes: the second `data generate` into the same file is refused at once, while
    the first holds it. The second starts only once the lock file names the first: on a busy machine the
    first can take longer than any fixed wait to get there (a 10 s poll then let the second take the lock
    and write d.jsonl, and the first was refused), and "at once" is the second's own time (proctools)."""
    out = tmp_path / "d.jsonl"
    cmd = [sys.executable, "-m", "cofine.cli.main", "data", "generate", "--distribution", "babyai",
           "--split", "val", "--n", "3000", "--workers", "1", "--no-progress", "--out", str(out)]  # fmt: skip
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    first = subprocess.Popen(cmd, env=env, stderr=subprocess.PIPE, text=True)
    try:
        lock = file_lock_path(out)
        wait_until(lambda: _holder_pid(lock) == first.pid, "the first generate holds the lock", first)
        second = subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        refused_in = Clock(second).until_exit("the second generate")
        err = second.communicate()[1]
        assert second.returncode == 2, err
        assert f"is in use by another cofine process: pid {first.pid}" in err
        assert refused_in < 60, refused_in
        assert first.poll() is None  # the first was holding the lock all along
    finally:
        clock = Clock(first)
        first.send_signal(signal.SIGINT)
        stopped_in = clock.until_exit("the first generate after SIGINT")
        first.communicate()
    assert stopped_in < 30, stopped_in
    assert not out.exists()


CONTEND = """
import os, sys
from cofine.errors import CofineError
from cofine.locks import acquire, release
lock_path, inside, rounds = sys.argv[1], sys.argv[2], int(sys.argv[3])
held = overlaps = 0
while held < rounds:
    try:
        lock = acquire(lock_path, "test")
    except CofineError:
        continue  # held by another: try again at once
    held += 1
    try:
        os.close(os.open(inside, os.O_CREAT | os.O_EXCL | os.O_WRONLY))  # the only holder marks its hold
    except FileExistsError:
        overlaps += 1  # another holder's mark is there: two hold the lock at once
    else:
        os.unlink(inside)
    release(lock)
print(overlaps, flush=True)
"""


def test_contending_processes_never_hold_the_lock_together(tmp_path):
    """Four processes take and release one lock 300 times each as fast as they can (the release unlinks
    the file, so takers race on old and new files): never two holders at once."""
    argv = [sys.executable, "-c", CONTEND, str(tmp_path / ".x.lock"), str(tmp_path / "inside"), "300"]
    procs = [subprocess.Popen(argv, stdout=subprocess.PIPE, text=True) for _ in range(4)]
    outs = [p.communicate(timeout=HANG_S)[0] for p in procs]
    assert [p.returncode for p in procs] == [0] * 4 and outs == ["0\n"] * 4, outs


def _written_by_another_just_before_the_lock(monkeypatch, out: Path) -> None:
    """Another writer finishes ``out`` after this command's first check and before it takes the lock."""
    import cofine.locks as locks

    real = locks.acquire

    def acquire(lock_path, what):
        out.write_text("{}\n")
        return real(lock_path, what)

    monkeypatch.setattr(locks, "acquire", acquire)


def test_generate_is_refused_once_locked_if_out_was_written_meanwhile(tmp_path, monkeypatch, capsys):
    """The check that --out does not exist is made again under the lock: before it, a generate that had
    waited to start while another one wrote --out generated everything and was refused only at the end."""
    import cofine.envs.dataset as dataset

    out = tmp_path / "d.jsonl"
    _written_by_another_just_before_the_lock(monkeypatch, out)
    monkeypatch.setattr(dataset, "generate_dataset", lambda *a, **k: pytest.fail("generated into an existing --out"))
    argv = ["data", "generate", "--distribution", "babyai", "--split", "val", "--n", "2", "--out", str(out)]
    assert main(argv) == 2
    assert f"{out} already exists; pass --overwrite" in capsys.readouterr().err
    assert out.read_text() == "{}\n"


def test_plan_and_score_are_refused_once_locked_if_out_was_written_meanwhile(tmp_path, monkeypatch, capsys):
    import argparse

    import cofine.scoring as scoring
    from cofine.cli.plan_checks import check_plan_args
    from cofine.envs import generate_dataset
    from cofine.io import write_jsonl

    plan_out = tmp_path / "plan.json"
    _written_by_another_just_before_the_lock(monkeypatch, plan_out)
    with pytest.raises(CofineError, match="already exists"):
        check_plan_args(argparse.Namespace(seed=0, n=2, gif=None, out=str(plan_out), overwrite=False))
    data, out = tmp_path / "d.jsonl", tmp_path / "s.jsonl"
    write_jsonl(data, generate_dataset("minicity", "val", 2, workers=1, progress=False)[0])
    _written_by_another_just_before_the_lock(monkeypatch, out)
    monkeypatch.setattr(scoring, "load_model", lambda *a, **k: pytest.fail("loaded a model for an existing --out"))
    assert main(["score", str(data), "--out", str(out), "--model", "tiny", "--no-progress"]) == 2
    assert f"{out} already exists; pass --overwrite" in capsys.readouterr().err
