"""Atomic writes leave nothing half-written; JSONL errors name the file and line."""

from __future__ import annotations

import json

import pytest

from cofine.errors import CofineError
from cofine.io import atomic_open, atomic_write_json, read_jsonl, versions, write_jsonl


def test_failed_write_leaves_no_file(tmp_path):
    target = tmp_path / "out.jsonl"
    with pytest.raises(RuntimeError):
        with atomic_open(target) as f:
            f.write("partial")
            raise RuntimeError("killed mid-write")
    assert not target.exists()
    assert list(tmp_path.iterdir()) == []


def test_failed_overwrite_keeps_the_old_file(tmp_path):
    target = tmp_path / "out.json"
    atomic_write_json(target, {"v": 1})
    with pytest.raises(RuntimeError):
        with atomic_open(target) as f:
            f.write("garbage")
            raise RuntimeError
    assert json.loads(target.read_text()) == {"v": 1}


def test_no_overwrite_refuses_existing(tmp_path):
    target = tmp_path / "x.jsonl"
    write_jsonl(target, [{"a": 1}])
    with pytest.raises(CofineError, match="already exists.*--overwrite"):
        write_jsonl(target, [{"a": 2}], overwrite=False)
    assert read_jsonl(target) == [{"a": 1}]


def test_unwritable_path_is_a_clear_error(tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("")
    with pytest.raises(CofineError, match="cannot write"):
        write_jsonl(blocker / "sub" / "x.jsonl", [{}])


def test_truncated_jsonl_names_the_line(tmp_path):
    p = tmp_path / "t.jsonl"
    p.write_text('{"a": 1}\n{"a": 2, "b": [1, 2\n')
    with pytest.raises(CofineError, match=r"t.jsonl:2 .*truncated"):
        read_jsonl(p)
    with pytest.raises(CofineError, match="does not exist"):
        read_jsonl(tmp_path / "missing.jsonl")


def test_versions_lists_the_libraries():
    v = versions()
    assert {"python", "torch", "transformers", "peft", "minigrid"} <= set(v)


def test_disk_full_means_names_what_was_written_and_passes_other_errors():
    import errno

    from cofine.io import DiskFullError, disk_full_means

    with pytest.raises(DiskFullError, match="^disk full while writing X; free space") as info:
        with disk_full_means("disk full while writing X; free space"):
            try:
                raise OSError(errno.ENOSPC, "No space left on device")
            except OSError as e:  # wrapped, as torch and atomic_open wrap it
                raise RuntimeError("save failed") from e
    assert isinstance(info.value.__cause__, RuntimeError)
    said = DiskFullError("sub-run train/x: free space")
    with pytest.raises(DiskFullError) as info, disk_full_means("outer"):
        raise said
    assert info.value is said  # already says which sub-run: unchanged
    with pytest.raises(ValueError), disk_full_means("outer"):
        raise ValueError("not the disk")
