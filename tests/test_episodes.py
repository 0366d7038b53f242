"""The episodes file and K-option conformal sets: one-line errors, and sets/metrics over mixed K."""

from __future__ import annotations

import json

import numpy as np
import pytest

from cofine.cli.main import main
from cofine.conformal import calibrate, evaluate_sets, prediction_sets
from cofine.episodes import Episode, Step, read_episodes, write_episodes
from cofine.errors import CofineError

HEADER = {"kind": "cofine-episodes", "schema": 1}


def _write(path, *lines):
    path.write_text("".join(json.dumps(x) + "\n" for x in (HEADER, *lines)))
    return path


def _ep(options, answer=0, eid="e"):
    return {"id": eid, "group": "g", "steps": [{"prompt": "q?", "options": options, "answer": answer}]}


@pytest.mark.parametrize(
    "line, match",
    [
        (_ep(["only"]), r"step 0: 1 option\(s\); a step needs at least 2"),
        (_ep(["a", "b"], answer=2), r"'answer' 2 is not the index of one of its 2 options \(0..1\)"),
        (_ep([f"o{i}" for i in range(27)]), "27 options, more than the 26 labels"),
        (_ep(["a", 3]), "'options' must be a list of strings"),
        ({"id": "e", "group": "g", "steps": [{"prompt": "q?"}]}, "step 0 must be an object with 'prompt', 'options'"),
    ],
)
def test_a_bad_episode_is_one_line_in_python_and_exit_2_on_the_cli(tmp_path, capsys, line, match):
    path = _write(tmp_path / "eps.jsonl", _ep(["x", "y"], eid="ok"), line)
    with pytest.raises(CofineError, match=match) as e:
        read_episodes(path)
    assert f"{path}:3" in str(e.value) and "\n" not in str(e.value)
    out = tmp_path / "s.jsonl"
    assert main(["score", str(path), "--model", "tiny", "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("cofine: error: ") and "\n" not in err and not out.exists()


def test_episodes_round_trip_and_refuse_a_repeated_id(tmp_path):
    eps = [Episode("a", "g", (Step("p", ("x", "y"), 1), Step("r", tuple("ABCDEFGHIJKLMNOPQ"), 16)))]
    write_episodes(tmp_path / "e.jsonl", eps)
    assert read_episodes(tmp_path / "e.jsonl") == eps
    _write(tmp_path / "d.jsonl", _ep(["x", "y"], eid="a"), _ep(["x", "y"], eid="a"))
    with pytest.raises(CofineError, match="repeats scenario 'a'"):
        read_episodes(tmp_path / "d.jsonl")


def test_sets_and_metrics_over_one_episode_of_k_2_4_6_17():
    """One episode whose steps offer 2, 4, 6 and 17 options (NaN-padded to 17): a set never holds an
    option its step lacks, δ = 0 gives exactly K, and top-1 ignores the padding."""
    ks = [2, 4, 6, 17]
    table = np.full((4, 17), np.nan)
    rng = np.random.default_rng(0)
    for t, k in enumerate(ks):
        table[t, :k] = rng.dirichlet(np.ones(k))
    answers = np.array([1, 3, 0, 16])
    table[np.arange(4), answers] += 0.5
    table /= np.nansum(table, axis=1, keepdims=True)
    assert (prediction_sets(table, 0.0).sum(axis=1) == ks).all()
    m = evaluate_sets([table], [answers], 0.0)
    assert m["set_size"] == np.mean(ks) and m["help_rate"] == 1.0 and m["coverage"] == 1.0
    assert m["top1_step_accuracy"] == 1.0  # the right option was boosted in each row
    cal = calibrate([table, table[:2]], [answers, answers[:2]], 0.5)
    assert 0 < cal.delta <= table[np.arange(4), answers].min() + 1e-12
    with pytest.raises(CofineError, match=r"scenario 0 step 0: the right option's index 2 is outside its 2 options"):
        calibrate([table], [np.array([2, 3, 0, 16])], 0.2)
