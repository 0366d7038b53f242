"""The plan progress file: only its last line can be torn; a bad line before it is an error, nothing dropped."""

from __future__ import annotations

import json

import pytest

from cofine.errors import CofineError
from cofine.planner.batch import PARTIAL_KIND, _load_partial


def _progress(path, n, middle=None, tail=""):
    lines = [json.dumps({"kind": PARTIAL_KIND, "run": {"run": 1}})]
    lines += [json.dumps({"seed": i, "outcome": "success"}) for i in range(n)]
    if middle is not None:
        lines[middle] = '{"seed": 3, "outc'
    path.write_text("\n".join(lines) + "\n" + tail)
    return path


def test_a_torn_last_line_is_dropped_and_the_rest_kept(tmp_path):
    p = _progress(tmp_path / "p.jsonl", 5, tail='{"seed": 5, "ou')
    assert [r["seed"] for r in _load_partial(p, {"run": 1})] == [0, 1, 2, 3, 4]
    assert len(p.read_text().splitlines()) == 6  # rewritten without the torn tail


def test_a_bad_line_in_the_middle_is_an_error_and_nothing_is_dropped(tmp_path):
    p = _progress(tmp_path / "p.jsonl", 66, middle=4)
    before = p.read_bytes()
    with pytest.raises(CofineError, match=r"p.jsonl:5 is not valid JSON and is not the last line, so no kill tore it; the 62 line\(s\) after it"):
        _load_partial(p, {"run": 1})
    assert p.read_bytes() == before
