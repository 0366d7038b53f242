"""Outputs that are not regular files: a FIFO at any output path is refused before it is opened (an open
for writing would block forever), and so is a device; nothing is written and the FIFO stays a FIFO."""

from __future__ import annotations

import json
import os
import signal
import stat

import pytest

from cofine.cli.main import main

CALIB = {"kind": "cofine-calibration", "schema": 1, "alpha": 0.1, "delta": 0.2, "qhat": 0.8, "k": 10, "n": 10,
         "full_sets": False, "model": "tiny:0", "adapter": None, "prompt_style": "paper"}  # fmt: skip
SCORES = [{"kind": "cofine-scores", "schema": 1, "model": "tiny:0", "adapter": None, "prompt_style": "paper",
           "dataset": "d.jsonl", "dataset_sha256": None, "n_scenarios": 1},
          {"id": "s0", "family": "GoTo", "actions": [1, 2], "probs": [[0.5, 0.5, 0, 0, 0, 0], [0, 0, 1, 0, 0, 0]]}]  # fmt: skip


@pytest.fixture
def alarm():
    def boom(*_):
        raise AssertionError("blocked on a FIFO")

    old = signal.signal(signal.SIGALRM, boom)
    signal.alarm(60)
    yield
    signal.alarm(0)
    signal.signal(signal.SIGALRM, old)


def _one_error(capsys, argv):
    assert main(argv) == 2, argv
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("cofine: error: "), err
    return err[0]


def test_a_fifo_as_any_output_is_refused(tmp_path, capsys, alarm):
    (tmp_path / "c.json").write_text(json.dumps(CALIB))
    (tmp_path / "s.jsonl").write_text("".join(json.dumps(x) + "\n" for x in SCORES))
    fifo = tmp_path / "f.jsonl"
    os.mkfifo(fifo)
    c, s, f = str(tmp_path / "c.json"), str(tmp_path / "s.jsonl"), str(fifo)
    plan = ["plan", "--seed", "1", "--oracle", "--model", "tiny", "--calibration", c]
    cases = [
        [*plan, "--interventions", f],
        [*plan, "--out", f, "--overwrite"],
        [*plan, "--gif", f],
        ["calibrate", s, "--out", f, "--overwrite"],
        ["evaluate", s, "--calibration", c, "--out", f, "--overwrite"],
        ["score", s, "--model", "tiny", "--out", f, "--overwrite"],
        ["data", "generate", "--distribution", "babyai", "--split", "val", "--n", "1", "--out", f, "--overwrite"],
    ]
    for argv in cases:
        assert "FIFO" in _one_error(capsys, argv), argv
    assert stat.S_ISFIFO(os.stat(fifo).st_mode)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["c.json", "f.jsonl", "s.jsonl"]


def test_open_regular_refuses_fifo_link_and_device(tmp_path, alarm):
    from cofine.errors import CofineError
    from cofine.io import open_regular

    os.mkfifo(tmp_path / "fifo")
    (tmp_path / "victim").write_text("precious\n")
    os.symlink(tmp_path / "victim", tmp_path / "link")
    for name, match in (("fifo", "FIFO"), ("link", "symbolic link")):
        with pytest.raises(CofineError, match=match):
            open_regular(tmp_path / name, os.O_WRONLY | os.O_APPEND | os.O_CREAT, "log", "choose another")
    with pytest.raises(CofineError, match="character device"):
        open_regular("/dev/null", os.O_WRONLY | os.O_APPEND, "log", "choose another")
    assert (tmp_path / "victim").read_text() == "precious\n"


def test_a_symlinked_score_resume_folder_is_refused(tmp_path, capsys):
    (tmp_path / "planted").mkdir()
    (tmp_path / ".s.jsonl.partial").symlink_to(tmp_path / "planted")
    data = tmp_path / "d.jsonl"
    data.write_text("")
    msg = _one_error(capsys, ["score", str(data), "--model", "tiny", "--out", str(tmp_path / "s.jsonl")])
    assert "is empty" in msg or "no scenarios" in msg  # the dataset is checked first; now a real one:
    from cofine.envs.registry import env_id

    rec = {"schema": 1, "id": "babyai-val-00000", "distribution": "babyai", "split": "val", "family": "GoTo",
           "mission": "go to the red ball", "env_id": env_id("babyai", "GoTo"), "seed": 7, "horizon": 1,
           "actions": [2], "action_names": ["go forward"], "steps": [{"percepts": [["wall", -1, 0]], "carrying": None}]}  # fmt: skip
    data.write_text(json.dumps(rec) + "\n")
    msg = _one_error(capsys, ["score", str(data), "--model", "tiny", "--out", str(tmp_path / "s.jsonl")])
    assert "symbolic link" in msg and list((tmp_path / "planted").iterdir()) == []
