"""`cofine score` vouches (dataset_sha256) for the bytes it read and scored, not for whatever the file
holds when scoring ends."""

from __future__ import annotations

import hashlib
import json

import cofine.scoring
from cofine.cli.main import main
from cofine.scores_file import read_scores

PERCEPTS = [["wall", -1, 0], ["red ball", 2, 1]]
REC = {
    "schema": 1, "distribution": "babyai", "split": "val", "family": "GoTo",
    "mission": "go to the red ball", "env_id": "cofine/BabyAI-GoTo-v0", "seed": 7, "horizon": 2,
    "actions": [2, 2], "action_names": ["go forward", "go forward"],
    "steps": [{"percepts": PERCEPTS, "carrying": None}, {"percepts": PERCEPTS, "carrying": None}],
}  # fmt: skip


def _dataset(path, n=2):
    path.write_text("".join(json.dumps({**REC, "id": f"babyai-val-{i:05d}"}) + "\n" for i in range(n)))
    return hashlib.sha256(path.read_bytes()).hexdigest()


def test_dataset_replaced_while_scoring_is_not_vouched_for(tmp_path, monkeypatch):
    data, out = tmp_path / "d.jsonl", tmp_path / "s.jsonl"
    read_sha = _dataset(data)
    real = cofine.scoring.load_model

    def replace_then_load(*a, **k):  # runs after the dataset was read: another writer replaces it
        _dataset(data, 3)
        return real(*a, **k)

    monkeypatch.setattr(cofine.scoring, "load_model", replace_then_load)
    assert main(["score", str(data), "--out", str(out), "--model", "tiny:0", "--no-progress"]) == 0
    header, recs = read_scores(out)
    assert header["dataset_sha256"] == read_sha != hashlib.sha256(data.read_bytes()).hexdigest()
    assert len(recs) == 2
