"""The experiment's score stage vouches (dataset_sha256) for the split bytes it read and scored, not for
whatever the file holds when scoring ends."""

from __future__ import annotations

import hashlib

import cofine.scoring
from cofine.experiments.config import load_experiment_config
from cofine.experiments.stages import RealStages
from cofine.experiments.sweep import SubRun
from cofine.scores_file import read_scores
from records import dataset_text


def _dataset(path, n):
    path.write_text(dataset_text(n))
    return hashlib.sha256(path.read_bytes()).hexdigest()


def test_split_replaced_while_scoring_is_not_vouched_for(tmp_path, monkeypatch):
    out = tmp_path / "run"
    (out / "data").mkdir(parents=True)
    data = out / "data" / "val.jsonl"
    read_sha = _dataset(data, 2)
    real = cofine.scoring.Scorer.score_episodes

    def replace_then_score(self, episodes):  # the split was read: another writer replaces it meanwhile
        _dataset(data, 3)
        return real(self, episodes)

    monkeypatch.setattr(cofine.scoring.Scorer, "score_episodes", replace_then_score)
    stages = RealStages(load_experiment_config("smoke", ["runtime.progress=false", "runtime.device=cpu"]))
    spec = {"model": "tiny:0", "adapter": None, "dtype": "fp32", "splits": ["val"], "style": "paper"}
    res = stages.score(SubRun("score", "pre", spec), out)
    header, recs = read_scores(out / res["files"]["val"])
    assert header["dataset_sha256"] == read_sha != hashlib.sha256(data.read_bytes()).hexdigest()
    assert len(recs) == 2
