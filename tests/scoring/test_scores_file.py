"""The cofine-scores JSONL format: round trip, validation errors naming file:line, dataset checks."""

from __future__ import annotations

import json

import numpy as np
import pytest

from cofine.errors import CofineError
from cofine.scores_file import as_arrays, check_against_dataset, read_scores, write_scores

HEADER = {"model": "tiny:0", "adapter": None, "prompt_style": "paper", "dataset": "cal.jsonl"}


def _records():
    return [
        {
            "id": "s0",
            "family": "GoTo",
            "actions": [1, 2],
            "probs": np.array([[0.5, 0.5, 0, 0, 0, 0], [0, 0, 1, 0, 0, 0]]),
        },
        {"id": "s1", "family": "PickUp", "actions": [3], "probs": [[0.1, 0.1, 0.1, 0.5, 0.1, 0.1]]},
    ]


def _write_lines(path, lines):
    path.write_text("".join(json.dumps(x) + "\n" for x in lines))


def test_roundtrip(tmp_path):
    p = tmp_path / "s.jsonl"
    write_scores(p, HEADER, _records())
    header, recs = read_scores(p)
    assert header["kind"] == "cofine-scores" and header["schema"] == 2 and header["n_scenarios"] == 2
    assert header["model"] == "tiny:0" and header["dataset_sha256"] is None
    assert [r["id"] for r in recs] == ["s0", "s1"]
    probs, acts, fams = as_arrays(recs)
    assert probs[0].shape == (2, 6) and probs[1].shape == (1, 6)
    np.testing.assert_array_equal(acts[0], [1, 2])
    assert fams == ["GoTo", "PickUp"]


def test_no_overwrite_keeps_original(tmp_path):
    p = tmp_path / "s.jsonl"
    write_scores(p, HEADER, _records())
    before = p.read_bytes()
    with pytest.raises(CofineError, match="already exists"):
        write_scores(p, HEADER, _records()[:1], overwrite=False)
    assert p.read_bytes() == before
    write_scores(p, HEADER, _records()[:1], overwrite=True)
    assert read_scores(p)[0]["n_scenarios"] == 1


def test_failed_write_leaves_no_file(tmp_path):
    p = tmp_path / "s.jsonl"
    bad = _records() + [{"id": "s2"}]  # missing keys -> KeyError mid-write
    with pytest.raises(KeyError):
        write_scores(p, HEADER, bad)
    assert list(tmp_path.iterdir()) == []


GOOD = {"id": "x", "family": "GoTo", "actions": [0], "probs": [[1, 0, 0, 0, 0, 0]]}


@pytest.mark.parametrize(
    "record,match",
    [
        ({**GOOD, "probs": [[0.5, 0.5, 0, 0, 0]]}, r"5 options, expected 6 \(schema 1\)"),
        ({**GOOD, "probs": [[0.5, 0.4, 0, 0, 0, 0]]}, "sum to 1"),
        ({**GOOD, "probs": [[1.5, -0.5, 0, 0, 0, 0]]}, "non-negative"),
        ({**GOOD, "actions": [6]}, "outside"),
        ({**GOOD, "actions": [0, 1]}, "must match"),
        ({**GOOD, "actions": ["0"]}, "integers"),
        ({k: v for k, v in GOOD.items() if k != "probs"}, "lacks probs"),
        ({**GOOD, "probs": "abc"}, "probs"),
    ],
)
def test_malformed_record_names_file_and_line(tmp_path, record, match):
    p = tmp_path / "s.jsonl"
    _write_lines(p, [{"kind": "cofine-scores", "schema": 1, "n_scenarios": 2}, GOOD, record])
    with pytest.raises(CofineError, match=match) as e:
        read_scores(p)
    assert f"{p}:3" in str(e.value) and "cofine score" in str(e.value)


def test_header_and_truncation_errors(tmp_path):
    p = tmp_path / "s.jsonl"
    with pytest.raises(CofineError, match="does not exist"):
        read_scores(p)
    p.write_text("")
    with pytest.raises(CofineError, match="empty"):
        read_scores(p)
    _write_lines(p, [{"kind": "cofine-dataset"}, GOOD])
    with pytest.raises(CofineError, match=r"s.jsonl:1: not a cofine scores file"):
        read_scores(p)
    _write_lines(p, [{"kind": "cofine-scores", "schema": 3}])
    with pytest.raises(CofineError, match="schema 3 is not one this cofine reads"):
        read_scores(p)
    _write_lines(p, [{"kind": "cofine-scores", "schema": 1, "n_scenarios": 3}, GOOD, {**GOOD, "id": "y"}])
    with pytest.raises(CofineError, match="truncated"):
        read_scores(p)
    p.write_text(json.dumps({"kind": "cofine-scores", "schema": 1}) + "\n" + '{"id": "x", "fam')
    with pytest.raises(CofineError, match=r"s.jsonl:2 is not valid JSON"):
        read_scores(p)


def test_check_against_dataset(tmp_path):
    header, recs = {"dataset": "cal.jsonl"}, _records()
    ds = [{"id": "s0", "actions": [1, 2]}, {"id": "s1", "actions": [3]}]
    check_against_dataset(header, recs, ds)  # matches: no error
    for bad in (ds[:1], [ds[1], ds[0]], [ds[0], {"id": "s1", "actions": [4]}]):
        with pytest.raises(CofineError, match="does not match dataset.*re-run cofine score"):
            check_against_dataset(header, recs, bad, scores_path="S.jsonl")
    d = tmp_path / "cal.jsonl"
    d.write_text("abc\n")
    with pytest.raises(CofineError, match="sha256"):
        check_against_dataset({"dataset_sha256": "0" * 64}, recs, ds, dataset_path=d)


RAGGED = {"id": "r", "family": "kitchen", "actions": [1, 3, 0],
          "probs": [[0.2, 0.8], [0.1, 0.1, 0.1, 0.7], [0.5, 0.1, 0.1, 0.1, 0.1, 0.1]],
          "options": [["a", "b"], ["a", "b", "c", "d"], list("abcdef")]}


def test_schema_2_reads_rows_of_their_own_width_nan_padded(tmp_path):
    p = tmp_path / "s.jsonl"
    write_scores(p, HEADER, [RAGGED, GOOD])
    _, recs = read_scores(p)
    probs, acts, fams = as_arrays(recs)
    assert probs[0].shape == (3, 6) and np.isnan(probs[0][0, 2:]).all() and probs[0][1, 3] == 0.7
    assert probs[1].shape == (1, 6) and not np.isnan(probs[1]).any()
    assert recs[0]["options"][1] == ["a", "b", "c", "d"] and fams == ["kitchen", "GoTo"]
    write_scores(p, HEADER, [{**RAGGED, "probs": probs[0]}], overwrite=True)  # a padded table is cut back
    assert read_scores(p)[1][0]["probs"] == RAGGED["probs"]


@pytest.mark.parametrize(
    "record,match",
    [
        ({**RAGGED, "probs": [[1.0], *RAGGED["probs"][1:]]}, "row 0 has 1 options"),
        ({**RAGGED, "actions": [2, 3, 0]}, "step 0 is 2, outside its 2 options 0..1"),
        ({**RAGGED, "options": [["a"], ["a", "b", "c", "d"], list("abcdef")]}, "one per probability"),
        ({**RAGGED, "probs": [[0.5, 0.5], [0.25] * 4, [1 / 27] * 27]}, "27 options, expected 2..26"),
        ({**RAGGED, "probs": [[0.5, [0.5]], *RAGGED["probs"][1:]]}, "numbers only"),
    ],
)
def test_schema_2_refuses_a_bad_ragged_record_in_one_line(tmp_path, record, match):
    p = tmp_path / "s.jsonl"
    _write_lines(p, [{"kind": "cofine-scores", "schema": 2, "n_scenarios": 1}, record])
    with pytest.raises(CofineError, match=match) as e:
        read_scores(p)
    assert f"{p}:2" in str(e.value) and "\n" not in str(e.value)
