"""Flags out of range are one `cofine: error:` line (exit 2), never a RuntimeError/ValueError traceback
and never silently another value."""

from __future__ import annotations

import json

import pytest

from cofine.cli.main import main

CALIB = {"kind": "cofine-calibration", "schema": 1, "alpha": 0.1, "delta": 0.2, "qhat": 0.8, "k": 10, "n": 10,
         "full_sets": False, "model": "tiny:0", "adapter": None, "prompt_style": "paper"}  # fmt: skip
HUGE = "9" * 23


@pytest.mark.parametrize(
    "extra,match",
    [(["--device", "meta"], "cannot run a model"), (["--device", "mps"], "MPS"), (["--device", "xla"], "cannot run"),
     (["--device", "cuda:7"], "CUDA"), (["--model", f"tiny:{HUGE}"], "is not a seed"),
     (["--model", "tiny:-3"], "is not a seed"), (["--batch-episodes", "0"], "--batch-episodes 0 must be at least 1"),
     (["--batch-episodes", "-4"], "at least 1"), (["--abandon-after", "nan"], "finite number"),
     (["--abandon-after", "inf"], "finite number"), (["--abandon-after", "-1"], "finite number")],
)  # fmt: skip
def test_plan_flags(extra, match, tmp_path, capsys):
    (tmp_path / "c.json").write_text(json.dumps(CALIB))
    argv = ["plan", "--seed", "1", "--oracle", "--model", "tiny", "--calibration", str(tmp_path / "c.json"), *extra]
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("cofine: error: ") and match in err[0], err


@pytest.mark.parametrize("seed", [HUGE, "-1", str(2**63)])
def test_train_seed_out_of_range(seed, tmp_path, capsys):
    from cofine.errors import CofineError
    from cofine.training import load_train_config

    with pytest.raises(CofineError, match="is not a seed"):
        load_train_config(None, [f"optim.seed={seed}"])
