"""The score cache checks each chunk when it reads it: a truncated, tampered or foreign chunk is deleted
with a warning and its entries are recomputed, never copied into a scores file; rows NaN-padded to the
chunk's widest row are legitimate."""

from __future__ import annotations

import numpy as np
import pytest

from cofine.scoring.cache import ScoreCache, prompt_key


def _filled(tmp_path):
    c = ScoreCache(tmp_path, "setup")
    c.put("a", np.array([0.5, 0.25, 0.25, 0, 0, 0], dtype=np.float32))
    c.put("b", np.array([0.9, 0.1], dtype=np.float32))  # padded with NaN to six in the chunk
    c.flush()
    (chunk,) = c.dir.glob("chunk-*.npz")
    return c, chunk


def test_mixed_widths_round_trip(tmp_path):
    _, chunk = _filled(tmp_path)
    c = ScoreCache(tmp_path, "setup")
    assert len(c) == 2 and c.get("b", 2).tolist() == pytest.approx([0.9, 0.1]) and c.get("a", 6)[0] == 0.5
    assert chunk.exists()


def _expect_dropped(tmp_path, chunk):
    with pytest.warns(UserWarning, match="score cache chunk .* is unusable .*recomputed"):
        c = ScoreCache(tmp_path, "setup")
    assert len(c) == 0 and not chunk.exists()


def test_truncated_chunk_is_recomputed_with_a_warning(tmp_path):
    _, chunk = _filled(tmp_path)
    chunk.write_bytes(chunk.read_bytes()[:-40])
    _expect_dropped(tmp_path, chunk)


def test_tampered_chunk_is_recomputed(tmp_path):
    _, chunk = _filled(tmp_path)
    with np.load(chunk) as z:
        keys, probs, digest = z["keys"], z["probs"], z["sha256"]
    np.savez(chunk, keys=keys, probs=probs * 3, sha256=digest)  # checksum no longer matches
    _expect_dropped(tmp_path, chunk)


@pytest.mark.parametrize(
    "row",
    [[1.5, 0.5, 0.5, 0.5, 0.5, 0.5], [np.nan, 1.0, 0, 0, 0, 0], [0.5, np.nan, 0.5, np.nan, np.nan, np.nan],
     [1.0, np.nan, np.nan, np.nan, np.nan, np.nan], [np.inf, 0, 0, 0, 0, 0], [-0.5, 1.5, 0, 0, 0, 0]],
)  # fmt: skip
def test_chunk_without_checksum_is_checked_row_by_row(row, tmp_path):
    c = ScoreCache(tmp_path, "setup")
    chunk = c.dir / "chunk-1-old.npz"
    np.savez(chunk, keys=np.array([prompt_key("a", 6)], dtype="U32"), probs=np.array([row], dtype=np.float32))
    _expect_dropped(tmp_path, chunk)


def test_foreign_files_named_like_chunks(tmp_path):
    c = ScoreCache(tmp_path, "setup")
    for body in (b"not a zip", b""):
        (c.dir / "chunk-x.npz").write_bytes(body)
        _expect_dropped(tmp_path, c.dir / "chunk-x.npz")
    np.savez(c.dir / "chunk-y.npz", keys=np.array([1, 2]), probs=np.zeros((2, 6), dtype=np.float32))
    _expect_dropped(tmp_path, c.dir / "chunk-y.npz")
