"""runtime.backend, ray_address, max_retries: bad values and a missing or unreachable Ray are one
`cofine: error:` line naming the key and the fix."""

from __future__ import annotations

import sys

import pytest

from cofine.cli.main import main
from cofine.errors import CofineError
from cofine.experiments import load_experiment_config
from cofine.experiments.executors import check_runtime, connect_ray


@pytest.mark.parametrize(("override", "message"), [
    ("runtime.backend=slurm", "runtime.backend 'slurm' is not one of local, ray"),
    ("runtime.ray_address=10.0.0.1:6379", "runtime.ray_address '10.0.0.1:6379' must be null (a Ray on this machine), "
                                          "auto (the cluster this node is part of) or ray://HOST:PORT"),
    ("runtime.ray_address=ray://", "runtime.ray_address 'ray://' must be null"),
    ("runtime.max_retries=-1", "runtime.max_retries must be >= 0, got -1"),
])
def test_bad_runtime_values_are_refused(override, message):
    with pytest.raises(CofineError, match="^" + message.replace("(", r"\(").replace(")", r"\)")):
        load_experiment_config("smoke", [override])


def test_the_defaults_keep_the_local_backend():
    rt = load_experiment_config("smoke").runtime
    assert (rt.backend, rt.ray_address, rt.max_retries, rt.share_gpus) == ("local", None, 3, False)
    for address in ("auto", "ray://head:10001"):
        assert load_experiment_config("smoke", [f"runtime.ray_address={address}"]).runtime.ray_address == address


def test_ray_backend_without_ray_is_one_line_before_the_folder_is_claimed(monkeypatch, tmp_path, capsys):
    monkeypatch.setitem(sys.modules, "ray", None)  # import ray raises ImportError
    with pytest.raises(CofineError, match=r"runtime.backend=ray needs the ray package.*pip install 'cofine\[ray\]'"):
        check_runtime(load_experiment_config("smoke", ["runtime.backend=ray"]).runtime)
    out = tmp_path / "run"
    assert main(["experiment", "smoke", "--out", str(out), "runtime.backend=ray"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("cofine: error: runtime.backend=ray needs the ray package") and err.count("\n") == 1
    assert not out.exists()
    assert main(["experiment", "smoke", "--out", str(out), "--plan", "runtime.backend=ray"]) == 2  # --plan too
    err = capsys.readouterr().err
    assert err.startswith("cofine: error: runtime.backend=ray needs the ray package") and err.count("\n") == 1
    assert not out.exists()


@pytest.mark.parametrize(("raised", "message"), [
    (ConnectionError("Could not find any running Ray instance.\nPlease specify the one to connect to"),
     r"cannot connect to the Ray cluster at runtime.ray_address=auto \(Could not find any running Ray instance. "
     r"Please specify the one to connect to\); "
     r"start it \(ray start --head\) or fix the address"),
    (ModuleNotFoundError("No module named 'grpc'"), r"runtime.ray_address=auto needs Ray Client"),
])
def test_a_cluster_that_cannot_be_reached_is_one_line(monkeypatch, raised, message):
    ray = pytest.importorskip("ray")
    if ray.is_initialized():
        pytest.skip("a Ray is already connected in this process")

    def fail(*args, **kwargs):
        raise raised

    monkeypatch.setattr(ray, "init", fail)
    with pytest.raises(CofineError, match=message):
        connect_ray("auto")
