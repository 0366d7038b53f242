"""`cofine calibrate`: writes a correct CALIB.json; bad input fails with one line, exit 2, no file."""

from __future__ import annotations

import json

import pytest

from cofine.cli.main import main
from cofine.conformal import calibrate, read_calibration
from cofine.scores_file import as_arrays, read_scores, write_scores


def test_calibrate_writes_record(tmp_path, capsys, make_scores):
    scores = make_scores(tmp_path / "cal.jsonl", 60, seed=1)
    out = tmp_path / "calib.json"
    assert main(["calibrate", str(scores), "--alpha", "0.1", "--out", str(out)]) == 0
    rec = json.loads(out.read_text())
    _, records = read_scores(scores)
    expected = calibrate(*as_arrays(records)[:2], 0.1)
    assert rec["kind"] == "cofine-calibration"
    assert (rec["alpha"], rec["delta"], rec["qhat"], rec["k"], rec["n"]) == (
        0.1,
        expected.delta,
        expected.qhat,
        55,  # ceil(61 * 0.9)
        60,
    )
    assert rec["full_sets"] is False and rec["empty_warning"] is None
    assert rec["model"] == "tiny:0" and rec["adapter"] is None and rec["scores"] == str(scores)
    assert len(rec["scores_sha256"]) == 64 and "numpy" in rec["versions"]
    cal, _ = read_calibration(out)
    assert cal == expected
    assert f"delta={expected.delta:.6g}" in capsys.readouterr().out


def test_calibrate_too_few_scenarios_warns(tmp_path, capsys, make_scores):
    import warnings

    scores = make_scores(tmp_path / "cal.jsonl", 10)
    out = tmp_path / "calib.json"
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # the CLI prints the message itself from cal.full_sets
        assert main(["calibrate", str(scores), "--alpha", "0.05", "--out", str(out)]) == 0
    rec = json.loads(out.read_text())
    assert rec["full_sets"] is True and rec["delta"] == 0.0 and rec["k"] == 11
    assert rec["empty_warning"].startswith("calibration set of D=")
    assert (
        "cofine: warning: calibration set of D=10 scenarios is too small for 1-alpha=0.95 (k=11 > D): delta = 0, "
        "every prediction set is the full action set; use at least 19 calibration scenarios"
    ) in capsys.readouterr().err


def test_calibration_record_without_scores_file_carries_training_fields(tmp_path):
    from cofine.conformal import calibration_record, full_sets_message

    data = tmp_path / "cal.jsonl"
    data.write_text("{}\n")
    cal = calibrate(*as_arrays([{"id": "a", "actions": [0], "probs": [[0.5, 0.5, 0, 0, 0, 0]]}])[:2], 0.4)
    ident = {"model": "tiny:0", "adapter": "adapter:x@1", "prompt_style": "paper", "dataset": str(data)}
    rec = calibration_record(cal, {**ident, "dataset_sha256": "ab"}, None, cal_metrics={"coverage": 1.0})
    assert {k: rec[k] for k in ident} == ident and rec["dataset_sha256"] == "ab"
    assert rec["scores"] is None and rec["scores_sha256"] is None and rec["cal_metrics"] == {"coverage": 1.0}
    assert rec["full_sets"] is True and rec["empty_warning"] == full_sets_message(cal) and "numpy" in rec["versions"]
    assert "cal_metrics" not in calibration_record(cal, ident, None)


@pytest.mark.parametrize("alpha", ["0", "1", "1.5", "-0.2"])
def test_bad_alpha(tmp_path, capsys, alpha, make_scores):
    scores = make_scores(tmp_path / "cal.jsonl", 20)
    out = tmp_path / "calib.json"
    assert main(["calibrate", str(scores), "--alpha", alpha, "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("cofine: error: alpha") and "(0, 1)" in err and "\n" not in err
    assert not out.exists()


def test_bad_inputs(tmp_path, capsys):
    out = tmp_path / "calib.json"
    # missing file
    assert main(["calibrate", str(tmp_path / "nope.jsonl"), "--out", str(out)]) == 2
    assert "does not exist" in capsys.readouterr().err
    # empty calibration set (valid header, no scenarios)
    empty = tmp_path / "empty.jsonl"
    write_scores(empty, {"model": "m"}, [])
    assert main(["calibrate", str(empty), "--out", str(out)]) == 2
    assert "no scenarios" in capsys.readouterr().err
    # malformed
    bad = tmp_path / "bad.jsonl"
    bad.write_text(
        '{"kind": "cofine-scores", "schema": 1}\n{"id": "x", "family": "GoTo", "actions": [0], "probs": [[1]]}\n'
    )
    assert main(["calibrate", str(bad), "--out", str(out)]) == 2
    assert f"{bad}:2" in capsys.readouterr().err
    assert not out.exists() and not any(p.name.startswith(".") for p in tmp_path.iterdir())


def test_existing_out_needs_overwrite(tmp_path, capsys, make_scores):
    scores = make_scores(tmp_path / "cal.jsonl", 30)
    out = tmp_path / "calib.json"
    out.write_text("keep me")
    assert main(["calibrate", str(scores), "--out", str(out)]) == 2
    assert "--overwrite" in capsys.readouterr().err and out.read_text() == "keep me"
    assert main(["calibrate", str(scores), "--out", str(out), "--overwrite"]) == 0
    assert json.loads(out.read_text())["kind"] == "cofine-calibration"
