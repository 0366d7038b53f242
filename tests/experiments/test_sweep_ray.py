"""`runtime.backend: ray` with a real local Ray (`ray_address: null`): the smoke sweep gives the local
backend's numbers leaf by leaf, and Ctrl-C or SIGTERM stops it with exit 130, no traceback and no process
left (the Ray it started included)."""

from __future__ import annotations

import importlib.util
import json
import os
import sys
from pathlib import Path

import pytest

from cofine.cli.main import main
from proctools import cmdline, cpu_seconds, descendants, stop_when_ready, wait_until

pytestmark = [pytest.mark.slow, pytest.mark.ray,
              pytest.mark.skipif(importlib.util.find_spec("ray") is None, reason="the ray extra is not installed")]

# what may differ between two runs of one config: wall clocks, throughput, dates, where it ran, the command
VOLATILE = {"elapsed_s", "seconds", "cal_seconds", "examples_per_s", "date", "node", "command", "invocations",
            "machine"}


def free_port() -> int:
    """A TCP port nothing listens on now."""
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def leaves(x, path: str = ""):
    """Every leaf of a JSON value as (path, value), less the :data:`VOLATILE` keys."""
    if isinstance(x, dict):
        for k in sorted(x):
            if k not in VOLATILE:
                yield from leaves(x[k], f"{path}.{k}")
    elif isinstance(x, list):
        yield (f"{path}#len", len(x))
        for i, v in enumerate(x):
            yield from leaves(v, f"{path}[{i}]")
    else:
        yield path, x


def same_results(a: dict, b: dict) -> list[str]:
    """The leaves where two results.json differ (the config's runtime section aside: it says how)."""
    a = {**a, "config": {**a["config"], "runtime": None}}
    b = {**b, "config": {**b["config"], "runtime": None}}
    la, lb = dict(leaves(a)), dict(leaves(b))
    return [k for k in sorted(set(la) | set(lb)) if la.get(k, "<missing>") != lb.get(k, "<missing>")]


def ray_processes() -> list[int]:
    """Processes of any Ray on this machine (its raylet, GCS, workers)."""
    out = []
    for p in Path("/proc").glob("[0-9]*"):
        line = cmdline(int(p.name))
        if "ray/core/src/ray" in line or line.startswith("ray::") or "ray/_private/workers" in line:
            out.append(int(p.name))
    return out


def test_smoke_on_a_local_ray_gives_the_local_backends_numbers_leaf_by_leaf(tmp_path, capsys):
    import ray

    if ray.is_initialized():  # a module fixture's Ray of an earlier test module
        ray.shutdown()
    before = set(ray_processes())
    local, on_ray = tmp_path / "local", tmp_path / "ray"
    assert main(["experiment", "smoke", "--out", str(local), "runtime.progress=false"]) == 0
    capsys.readouterr()
    assert main(["experiment", "smoke", "--out", str(on_ray), "runtime.progress=false", "runtime.backend=ray"]) == 0
    err = capsys.readouterr().err
    a, b = (json.loads((d / "results.json").read_text()) for d in (local, on_ray))
    assert len(b["run"]["subruns"]) == 35
    assert same_results(a, b) == []
    nodes = {s["node"]["node"] for s in b["run"]["subruns"].values()}
    assert len(nodes) == 1 and None not in nodes  # every sub-run ran as a task of the Ray started here
    assert all(s["node"]["node"] is None for s in a["run"]["subruns"].values())
    assert f"on {os.uname().nodename} node {next(iter(nodes))[:8]}" in err  # the progress line says where
    assert not ray.is_initialized()  # the Ray it started is shut down, and no process of it is left
    wait_until(lambda: not set(ray_processes()) - before, "the local Ray's processes exit", timeout=60)


def _stop(cmd: list[str], how: str, needle: str = "train ua-l0-s0: started") -> tuple[int, str, set[int]]:
    """Stop ``cmd`` as ``how`` says once a stderr line holds ``needle`` and a sub-run is running in a Ray
    worker; returns (exit code, stderr, the processes below it still alive 30 s later). It must exit
    within 60 s of its own time."""
    def ready(proc) -> bool:
        return any(cmdline(p).startswith("ray::_ray_call") and cpu_seconds(p) > 0.5 for p in descendants(proc.pid))

    stopped = stop_when_ready(cmd, needle, how, ready, "a sub-run runs in a Ray worker")
    assert stopped.stopped_in < 60, stopped.stopped_in
    return stopped.rc, stopped.err, stopped.left


def test_stopping_a_ray_sweep_cancels_its_tasks_stops_its_ray_and_the_rerun_reuses(tmp_path):
    """SIGTERM to the main process, then Ctrl-C to the process group of the same command run again: each
    time exit 130, one line, no traceback, no process of it or of the Ray it started left; the second
    reuses every sub-run the first finished."""
    out = tmp_path / "run"
    cmd = [sys.executable, "-m", "cofine.cli.main", "experiment", "smoke", "--out", str(out), "runtime.backend=ray",
           "runtime.progress=false", "methods.seeds=[0]", "methods.cofine_lambdas=[0.1]", "methods.ui=false"]
    rc, err, left = _stop(cmd, "SIGTERM")
    assert rc == 130 and "cofine: interrupted" in err and "Traceback" not in err, err
    assert not left, f"processes of the stopped sweep left: {[cmdline(p)[:80] for p in left]}\n{err}"
    finished = sorted(p.stem for p in (out / "done").glob("*.json"))
    assert "data-train" in finished and not (out / "results.json").exists(), finished
    rc, again, left = _stop(cmd, "Ctrl-C", ": started")  # its first start comes after the reused ones
    assert rc == 130 and "cofine: interrupted" in again and "Traceback" not in again, again
    assert not left, f"processes of the stopped sweep left: {[cmdline(p)[:80] for p in left]}\n{again}"
    assert again.count("done earlier, reused") == len(finished), again


def test_a_failed_ray_client_connection_leaves_this_process_able_to_start_a_ray():
    """A ``ray://`` address with no server fails with one CofineError, and Ray's process-wide client
    mode is off again: a later local Ray of this process starts (it used to fail in Ray's own
    internal-kv assert, which poisoned every later Ray test of one pytest process)."""
    import ray
    from ray._private import client_mode_hook

    from cofine.errors import CofineError
    from cofine.experiments.executors import connect_ray

    if ray.is_initialized():
        ray.shutdown()
    address = f"ray://127.0.0.1:{free_port()}"
    with pytest.raises(CofineError, match=rf"cannot connect to the Ray cluster at runtime.ray_address={address} "):
        connect_ray(address)
    assert not client_mode_hook.is_client_mode_enabled and not ray.is_initialized()
    ray_, owned = connect_ray(None)
    try:
        assert owned and ray.is_initialized() and ray.cluster_resources().get("CPU", 0) > 0
    finally:
        ray_.shutdown()


def _failing_init(monkeypatch, failures: int) -> list[str]:
    """``ray.init`` answering ``failures`` times as Ray Client does when the server failed to start the
    client's own server process, then connecting (the calls' addresses are returned)."""
    import ray

    calls: list[str] = []

    def init(address=None, **kwargs):
        calls.append(address)
        if len(calls) <= failures:
            raise ConnectionAbortedError("Initialization failure from server:\nTraceback (most recent call last):\n"
                                         "RuntimeError: Starting Ray client server failed. See "
                                         "ray_client_server_23001.err for detailed logs.")

    monkeypatch.setattr(ray, "init", init)
    monkeypatch.setattr("cofine.experiments.executors.time.sleep", lambda s: None)
    return calls


def test_a_ray_client_server_that_fails_to_start_the_clients_server_is_tried_again(monkeypatch):
    from cofine.experiments.executors import RAY_CLIENT_TRIES, connect_ray

    calls = _failing_init(monkeypatch, RAY_CLIENT_TRIES - 1)
    _, owned = connect_ray("ray://127.0.0.1:10001")
    assert owned and calls == ["ray://127.0.0.1:10001"] * RAY_CLIENT_TRIES


def test_a_ray_client_server_failing_every_try_names_its_cause(monkeypatch):
    from cofine.errors import CofineError
    from cofine.experiments.executors import RAY_CLIENT_TRIES, connect_ray

    calls = _failing_init(monkeypatch, RAY_CLIENT_TRIES)
    with pytest.raises(CofineError, match=r"ray://127.0.0.1:10001 \(Initialization failure from server: "
                                          r"RuntimeError: Starting Ray client server failed\. See "
                                          r"ray_client_server_23001\.err"):
        connect_ray("ray://127.0.0.1:10001")
    assert len(calls) == RAY_CLIENT_TRIES


def test_a_local_start_that_fails_is_not_tried_again(monkeypatch):
    from cofine.errors import CofineError
    from cofine.experiments.executors import connect_ray

    calls = _failing_init(monkeypatch, 99)
    with pytest.raises(CofineError, match="runtime.ray_address=null"):
        connect_ray(None)
    assert calls == [None]
