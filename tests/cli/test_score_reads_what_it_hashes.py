"""`cofine score` vouches (dataset_sha256) for the bytes it read and scored, not for whatever the file
holds when scoring ends."""

from __future__ import annotations

import hashlib

import cofine.scoring
from cofine.cli.main import main
from cofine.scores_file import read_scores
from records import dataset_text


def _dataset(path, n=2):
    path.write_text(dataset_text(n))
    return hashlib.sha256(path.read_bytes()).hexdigest()


def test_header_vouches_for_the_dataset_scored(tmp_path):
    data, out = tmp_path / "d.jsonl", tmp_path / "s.jsonl"
    sha = _dataset(data)
    assert main(["score", str(data), "--out", str(out), "--model", "tiny:0", "--no-progress"]) == 0
    header, recs = read_scores(out)
    assert header["dataset_sha256"] == sha and len(recs) == 2


def test_dataset_replaced_after_it_was_checked_is_refused(tmp_path, monkeypatch, capsys):
    data, out = tmp_path / "d.jsonl", tmp_path / "s.jsonl"
    _dataset(data)
    real = cofine.scoring.load_model

    def replace_then_load(*a, **k):  # runs after the dataset was checked: another writer replaces it
        _dataset(data, 3)
        return real(*a, **k)

    monkeypatch.setattr(cofine.scoring, "load_model", replace_then_load)
    assert main(["score", str(data), "--out", str(out), "--model", "tiny:0", "--no-progress"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("cofine: error:") and "changed while it was scored" in err[0]
    assert not out.exists() and not list(tmp_path.glob("*.tmp*"))


def test_dataset_changed_while_streaming_is_refused(tmp_path, monkeypatch, capsys):
    """The scorer reads the dataset as it scores: a record rewritten after the check, before the scorer
    reaches it, must not end up in a file whose header vouches for the checked bytes."""
    data, out = tmp_path / "d.jsonl", tmp_path / "s.jsonl"
    _dataset(data, 60)  # ~25 kB: the last line is beyond what the reader has buffered after the first window
    monkeypatch.setattr(cofine.scoring.scorer, "SCORE_WINDOW", 1)  # one scenario per window
    real = cofine.scoring.Scorer.score_prompts
    calls = []

    def edit_after_first_window(self, *a, **k):
        calls.append(1)
        if len(calls) == 1:  # the last scenario, not yet read, now expects other actions
            lines = data.read_text().splitlines()
            lines[-1] = lines[-1].replace('"actions": [2, 2]', '"actions": [2, 1]')
            data.write_text("\n".join(lines) + "\n")
        return real(self, *a, **k)

    monkeypatch.setattr(cofine.scoring.Scorer, "score_prompts", edit_after_first_window)
    assert main(["score", str(data), "--out", str(out), "--model", "tiny:0", "--no-progress"]) == 2
    assert len(calls) == 60
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "changed while it was scored" in err[0]
    assert not out.exists()
