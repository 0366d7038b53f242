"""A link at a lock path is refused, never followed: its target is left as it was."""

from __future__ import annotations

import os

import pytest

from cofine.cli.main import main
from cofine.errors import CofineError
from cofine.locks import acquire, dir_lock_path, release


def test_a_symlink_at_a_lock_path_is_refused_and_its_target_untouched(tmp_path):
    victim = tmp_path / "victim.txt"
    victim.write_text("precious\n")
    lock = tmp_path / ".s.jsonl.lock"
    os.symlink(victim, lock)
    with pytest.raises(CofineError, match="is a symbolic link; cofine does not follow links"):
        acquire(lock, "scores s.jsonl")
    assert victim.read_text() == "precious\n" and lock.is_symlink()
    os.symlink(tmp_path / "nowhere", tmp_path / ".t.lock")  # a dangling link would be created through, too
    with pytest.raises(CofineError, match="symbolic link"):
        acquire(tmp_path / ".t.lock", "t")
    assert not (tmp_path / "nowhere").exists()


def test_cofine_score_refuses_a_linked_lock_in_one_line(tmp_path, capsys, mixed_k_episodes):
    from cofine.episodes import write_episodes

    victim = tmp_path / "victim.txt"
    victim.write_text("precious\n")
    write_episodes(tmp_path / "val.jsonl", mixed_k_episodes(2, 0))
    os.symlink(victim, tmp_path / ".s.jsonl.lock")
    rc = main(["score", str(tmp_path / "val.jsonl"), "--model", "tiny", "--out", str(tmp_path / "s.jsonl")])
    err = capsys.readouterr().err.strip()
    assert rc == 2 and err.startswith("cofine: error: ") and "symbolic link" in err and "\n" not in err
    assert victim.read_text() == "precious\n" and not (tmp_path / "s.jsonl").exists()


def test_a_regular_lock_still_works(tmp_path):
    lk = acquire(dir_lock_path(tmp_path / "run"), "run folder")
    release(lk)
