"""bench/ scripts: bad input is a one-line usage error with exit 2, never a traceback."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

BENCH = Path(__file__).parents[1] / "bench"


def _run(script: str, *argv: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, str(BENCH / script), *argv], capture_output=True, text=True, timeout=300)


@pytest.mark.parametrize(
    ("script", "argv", "message"),
    [
        ("bench_learning.py", ["--recipes", "nosuch"], "invalid choice: 'nosuch'"),
        ("bench_learning.py", ["--recipes", "--recipe", "lora.r"], "--recipe 'lora.r': write NAME='key=value ...'"),
        ("bench_learning.py", ["--model", "tiny", "--recipes", "--recipe", "x=lora.rank=4", "--n-train", "2",
                               "--n-cal", "2"], "unknown config key 'lora.rank' in section 'lora'"),
        ("bench_training.py", ["--model", "/nosuch/model", "--steps", "1"], "model path /nosuch/model does not exist"),
        ("probe_pickup.py", ["{tmp}"], "holds no experiment (no config.yaml)"),
        ("probe_pickup.py", ["{tmp}/plain"], "without train.lora.top_layers, so it caches no activations"),
        ("probe_pickup.py", ["{tmp}/top", "--adapter", "{tmp}/nosuch"], "nosuch does not exist or is not a folder"),
    ],
)
def test_bad_input_is_a_one_line_error(tmp_path, script, argv, message):
    (tmp_path / "plain").mkdir()
    (tmp_path / "plain" / "config.yaml").write_text("model: tiny\ntrain: {}\n")  # a run of every layer
    (tmp_path / "top").mkdir()
    (tmp_path / "top" / "config.yaml").write_text("model: tiny\ntrain: {lora: {top_layers: 1}}\n")
    argv = [a.format(tmp=tmp_path) for a in argv]
    out = tmp_path / "out"
    res = _run(script, *argv, *(["--out", str(out)] if script == "bench_learning.py" else []))
    assert res.returncode == 2, res.stderr
    assert message in res.stderr and "Traceback" not in res.stderr
    assert not out.exists()  # nothing generated or written before the error
