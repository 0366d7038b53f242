"""`cofine evaluate`: paper-layout table + JSON, several alphas, identity checks, bad input."""

from __future__ import annotations

import json

import pytest

from cofine.cli.main import main
from cofine.conformal import evaluate_sets, sweep_alphas
from cofine.scores_file import as_arrays, read_scores


@pytest.fixture
def files(tmp_path, make_scores):
    cal = make_scores(tmp_path / "cal.jsonl", 80, seed=1)
    val = make_scores(tmp_path / "val.jsonl", 40, seed=2)
    return tmp_path, cal, val


def test_evaluate_with_calibration_file(files, capsys):
    tmp, cal, val = files
    calib = tmp / "calib.json"
    assert main(["calibrate", str(cal), "--alpha", "0.1", "--out", str(calib)]) == 0
    out = tmp / "res.json"
    assert main(["evaluate", str(val), "--calibration", str(calib), "--out", str(out), "--per-family"]) == 0
    text = capsys.readouterr().out
    assert "Set Size ↓" in text and "Verification Rate ↑" in text and "PickUpThenGoTo" in text
    res = json.loads(out.read_text())
    assert res["kind"] == "cofine-evaluation" and len(res["rows"]) == 1
    row = res["rows"][0]
    delta = json.loads(calib.read_text())["delta"]
    _, vrec = read_scores(val)
    probs, acts, fams = as_arrays(vrec)
    expected = evaluate_sets(probs, acts, delta, fams)
    for key in ("set_size", "help_rate", "coverage", "verification_rate", "empty_step_rate"):
        assert row[key] == pytest.approx(expected[key])
    assert row["coverage_target"] == pytest.approx(0.9) and row["n_cal"] == 80
    assert set(row["per_family"]) == {"GoTo", "PickUp", "PickUpThenGoTo", "PutNext"}
    assert res["calibration_source"]["calibration"] == str(calib)
    assert "per_action" not in res
    assert main(["evaluate", str(val), "--calibration", str(calib), "--per-action", "--out", str(out), "--overwrite"]) == 0
    assert "top-1 recall" in capsys.readouterr().out
    per = json.loads(out.read_text())["per_action"]
    assert sum(r["expert_steps"] for r in per) == sum(len(a) for a in acts) == sum(r["ranked_first"] for r in per)


def test_evaluate_several_alphas(files, capsys):
    tmp, cal, val = files
    out = tmp / "res.json"
    argv = [
        "evaluate",
        str(val),
        "--cal-scores",
        str(cal),
        "--alpha",
        "0.05",
        "--alpha",
        "0.2",
        "--out",
        str(out),
    ]
    assert main(argv) == 0
    lines = capsys.readouterr().out.splitlines()
    assert any(line.startswith("0.95") for line in lines) and any(line.startswith("0.8") for line in lines)
    rows = json.loads(out.read_text())["rows"]
    c = as_arrays(read_scores(cal)[1])
    v = as_arrays(read_scores(val)[1])
    expected = sweep_alphas(c[0], c[1], v[0], v[1], [0.05, 0.2])
    assert [r["delta"] for r in rows] == [e["delta"] for e in expected]
    assert rows[0]["set_size"] >= rows[1]["set_size"]


def test_too_few_calibration_scenarios_are_reported_per_alpha(tmp_path, capsys, make_scores):
    import warnings

    cal = make_scores(tmp_path / "cal.jsonl", 10, seed=1)
    val = make_scores(tmp_path / "val.jsonl", 10, seed=2)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # told on stderr from the rows' full_sets, not by a Python warning
        assert main(["evaluate", str(val), "--cal-scores", str(cal), "--alpha", "0.05", "--alpha", "0.5"]) == 0
    err = capsys.readouterr().err
    assert (  # the one k > D text (conformal.full_sets_message), as `cofine calibrate` prints it
        "cofine: warning: calibration set of D=10 scenarios is too small for 1-alpha=0.95 (k=11 > D): delta = 0, "
        "every prediction set is the full action set; use at least 19 calibration scenarios"
    ) in err
    assert "1-alpha=0.5 " not in err and err.count("cofine: warning:") == 1


def test_model_mismatch_refused_unless_allowed(tmp_path, capsys, make_scores):
    cal = make_scores(tmp_path / "cal.jsonl", 40, model="tiny:0")
    val = make_scores(tmp_path / "val.jsonl", 20, model="embedded:gemma", seed=3)
    out = tmp_path / "res.json"
    assert main(["evaluate", str(val), "--cal-scores", str(cal), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "model 'tiny:0' vs 'embedded:gemma'" in err and "--allow-mismatch" in err and not out.exists()
    calib = tmp_path / "calib.json"
    assert main(["calibrate", str(cal), "--alpha", "0.1", "--out", str(calib)]) == 0
    assert main(["evaluate", str(val), "--calibration", str(calib)]) == 2
    capsys.readouterr()
    assert main(["evaluate", str(val), "--calibration", str(calib), "--allow-mismatch"]) == 0
    assert "allowed by --allow-mismatch" in capsys.readouterr().err
    adapter_val = make_scores(tmp_path / "val2.jsonl", 20, adapter="lora:abc", seed=3)
    assert main(["evaluate", str(adapter_val), "--calibration", str(calib)]) == 2
    assert "adapter None vs 'lora:abc'" in capsys.readouterr().err


def test_bad_inputs(files, capsys):
    tmp, cal, val = files
    out = tmp / "res.json"
    assert main(["evaluate", str(val), "--cal-scores", str(cal), "--alpha", "1.2", "--out", str(out)]) == 2
    assert "alpha" in capsys.readouterr().err
    assert main(["evaluate", str(val), "--calibration", str(tmp / "none.json")]) == 2
    assert "does not exist" in capsys.readouterr().err
    notcal = tmp / "x.json"
    notcal.write_text('{"kind": "something"}')
    assert main(["evaluate", str(val), "--calibration", str(notcal)]) == 2
    assert "not a cofine calibration file" in capsys.readouterr().err
    calib = tmp / "calib.json"
    main(["calibrate", str(cal), "--out", str(calib)])
    assert main(["evaluate", str(val), "--calibration", str(calib), "--alpha", "0.1"]) == 2
    assert "--alpha goes with --cal-scores" in capsys.readouterr().err
    out.write_text("old")
    assert main(["evaluate", str(val), "--calibration", str(calib), "--out", str(out)]) == 2
    assert out.read_text() == "old"
    assert main(["evaluate", str(tmp / "missing.jsonl"), "--calibration", str(calib)]) == 2
    with pytest.raises(SystemExit):  # argparse: one of --calibration / --cal-scores is required
        main(["evaluate", str(val)])
