"""Fuzz every file reader: random bytes, gzip/latin-1, truncation at every line, type-swapped
fields and duplicated records must each be a CofineError (CLI: exit 2, one line), never a traceback or
a silent acceptance, and no reader leaves a file behind."""

from __future__ import annotations

import copy
import gzip
import json
import random
from pathlib import Path

import pytest

from cofine.cli.main import main
from cofine.config import read_yaml_mapping
from cofine.conformal import read_calibration
from cofine.envs.dataset_file import read_dataset
from cofine.episodes import read_episodes
from cofine.errors import CofineError
from cofine.scores_file import read_scores
from cofine.scoring.adapter_file import read_adapter_meta

PERCEPTS = [["wall", -1, 0], ["red ball", 2, 1]]
DATASET_REC = {
    "schema": 1, "id": "babyai-val-00000", "distribution": "babyai", "split": "val", "family": "GoTo",
    "mission": "go to the red ball", "env_id": "cofine/BabyAI-GoTo-v0", "seed": 7, "horizon": 2,
    "actions": [2, 2], "action_names": ["go forward", "go forward"],
    "steps": [{"percepts": PERCEPTS, "carrying": None}, {"percepts": PERCEPTS, "carrying": "red ball"}],
}  # fmt: skip
SCORES_HEAD = {"kind": "cofine-scores", "schema": 1, "model": "tiny:0", "adapter": None,
               "prompt_style": "paper", "dataset": "d.jsonl", "dataset_sha256": None, "n_scenarios": 2}  # fmt: skip
SCORES_REC = {"id": "s0", "family": "GoTo", "actions": [1, 2], "probs": [[0.5, 0.5, 0, 0, 0, 0], [0, 0, 1, 0, 0, 0]]}
CALIB = {"kind": "cofine-calibration", "schema": 1, "alpha": 0.1, "delta": 0.2, "qhat": 0.8, "k": 10, "n": 10,
         "full_sets": False, "model": "tiny:0", "adapter": None, "prompt_style": "paper"}  # fmt: skip
YAML = "model:\n  name: tiny\noptim:\n  lr: 1.0e-3\n  epochs: 2\n"
ADAPTER_META = {"base_model": "tiny:0", "delta": 0.5, "alpha": 0.05, "method": "cofine"}


def dataset_text(n: int = 3) -> str:
    recs = [dict(copy.deepcopy(DATASET_REC), id=f"babyai-val-{i:05d}") for i in range(n)]
    return "".join(json.dumps(r) + "\n" for r in recs)


def scores_text(n: int = 2) -> str:
    head = dict(SCORES_HEAD, n_scenarios=n)
    return "".join(json.dumps(x) + "\n" for x in [head, *(dict(SCORES_REC, id=f"s{i}") for i in range(n))])


# reader, name of the file it reads, valid content
READERS = {
    "dataset": (read_dataset, "d.jsonl", dataset_text()),
    "scores": (read_scores, "s.jsonl", scores_text()),
    "calibration": (read_calibration, "c.json", json.dumps(CALIB)),
    "yaml": (read_yaml_mapping, "c.yaml", YAML),
    "adapter_meta": (lambda p: read_adapter_meta(p.parent, p.name), "cofine_adapter.json", json.dumps(ADAPTER_META)),
}


def expect_error(reader, path: Path, match: str | None = None) -> str:
    """``reader(path)`` raises CofineError naming the file, and the folder gains no file."""
    before = sorted(p.name for p in path.parent.iterdir())
    with pytest.raises(CofineError, match=match) as e:
        reader(path)
    assert sorted(p.name for p in path.parent.iterdir()) == before
    assert path.name in str(e.value), str(e.value)
    return str(e.value)


@pytest.mark.parametrize("kind", READERS)
def test_valid_file_reads(kind, tmp_path):
    reader, name, text = READERS[kind]
    (tmp_path / name).write_text(text)
    assert reader(tmp_path / name)


@pytest.mark.parametrize("kind", READERS)
def test_random_bytes_gzip_and_latin1(kind, tmp_path):
    reader, name, text = READERS[kind]
    p = tmp_path / name
    rng = random.Random(11)
    for _ in range(20):
        p.write_bytes(bytes(rng.randrange(256) for _byte in range(rng.randrange(1, 400))))
        expect_error(reader, p)
    p.write_bytes(gzip.compress(text.encode()))
    assert "gzip" in expect_error(reader, p)
    p.write_bytes(text.replace("go to", "gö to").replace("tiny", "tïny").encode("latin-1"))
    assert "UTF-8" in expect_error(reader, p)


@pytest.mark.parametrize("kind", ["dataset", "scores", "calibration", "adapter_meta"])
def test_truncation_at_every_line(kind, tmp_path):
    reader, name, text = READERS[kind]
    if kind in ("calibration", "adapter_meta"):
        text = json.dumps(json.loads(text), indent=1)  # several lines
    p = tmp_path / name
    lines = text.splitlines(keepends=True)
    for k in range(len(lines)):
        head = "".join(lines[:k])
        p.write_text(head + lines[k].rstrip("\n")[:-1])  # cut inside line k (at least its last character)
        expect_error(reader, p)


def test_truncation_at_a_line_boundary_is_caught_by_the_count_or_the_meta(tmp_path):
    p = tmp_path / "s.jsonl"
    p.write_text("".join(scores_text(3).splitlines(keepends=True)[:3]))
    expect_error(read_scores, p, "header says 3 scenarios but the file has 2")
    d = tmp_path / "d.jsonl"
    d.write_text(dataset_text(3))
    (tmp_path / "d.jsonl.meta.json").write_text(json.dumps({"kind": "cofine-dataset-meta", "sha256": "0" * 64}))
    expect_error(read_dataset, d, "does not match its metadata")


SWAPS = ("7", 7, 1.5, True, None, [], {}, [1, "x"], "")


def _swapped(base: dict, allowed: dict[str, tuple]) -> list[tuple[str, object]]:
    """(key, value) for each key and each swap value of another type that is not allowed for it."""
    out = []
    for key, value in base.items():
        for v in SWAPS:
            if type(v) is type(value):
                continue
            if key in allowed and any(v == a and type(v) is type(a) for a in allowed[key]):
                continue
            out.append((key, v))
    return out


DATASET_OK = {"split": SWAPS, "action_names": SWAPS}  # not read by any stage
SCORES_OK = {"family": (None, "7", "")}
HEADER_OK = {k: (None, "7", "") for k in ("model", "adapter", "prompt_style", "dataset", "dataset_sha256")}
HEADER_OK["n_scenarios"] = (None,)
HEADER_OK["kind"] = HEADER_OK["schema"] = ()
CALIB_OK = {"kind": (), "schema": SWAPS, "qhat": (7, 1.5), "k": (7,), "n": (7,)}
CALIB_OK.update({k: (None, "7", "") for k in ("model", "adapter", "prompt_style")})


@pytest.mark.parametrize("key,value", _swapped(DATASET_REC, DATASET_OK))
def test_dataset_type_swapped_field(key, value, tmp_path):
    rec = dict(copy.deepcopy(DATASET_REC), **{key: value})
    p = tmp_path / "d.jsonl"
    p.write_text(json.dumps(rec) + "\n")
    expect_error(read_dataset, p)


@pytest.mark.parametrize(
    "step",
    [7, "x", None, {"carrying": None}, {"percepts": "wall"}, {"percepts": [["wall", -1]]},
     {"percepts": [["wall", "-1", 0]]}, {"percepts": [[3, -1, 0]]}, {"percepts": [["wall", 1.5, 0]]},
     {"percepts": PERCEPTS, "carrying": 3}],
)  # fmt: skip
def test_dataset_malformed_step(step, tmp_path):
    rec = copy.deepcopy(DATASET_REC)
    rec["steps"][1] = step
    p = tmp_path / "d.jsonl"
    p.write_text(json.dumps(rec) + "\n")
    assert "step 1" in expect_error(read_dataset, p)


@pytest.mark.parametrize("key,value", _swapped(SCORES_REC, SCORES_OK))
def test_scores_type_swapped_record_field(key, value, tmp_path):
    p = tmp_path / "s.jsonl"
    p.write_text(json.dumps(dict(SCORES_HEAD, n_scenarios=1)) + "\n" + json.dumps({**SCORES_REC, key: value}) + "\n")
    assert f"{p}:2" in expect_error(read_scores, p)


@pytest.mark.parametrize("key,value", _swapped(SCORES_HEAD, HEADER_OK))
def test_scores_type_swapped_header_field(key, value, tmp_path):
    p = tmp_path / "s.jsonl"
    p.write_text(json.dumps({**SCORES_HEAD, "n_scenarios": 1, key: value}) + "\n" + json.dumps(SCORES_REC) + "\n")
    assert f"{p}:1" in expect_error(read_scores, p)


def test_probabilities_as_strings_are_refused(tmp_path):
    p = tmp_path / "s.jsonl"
    rec = {**SCORES_REC, "probs": [[str(x) for x in row] for row in SCORES_REC["probs"]]}
    p.write_text(json.dumps(dict(SCORES_HEAD, n_scenarios=1)) + "\n" + json.dumps(rec) + "\n")
    expect_error(read_scores, p, "not strings")


def test_header_count_as_a_string_says_so(tmp_path):
    p = tmp_path / "s.jsonl"
    p.write_text(scores_text(2).replace('"n_scenarios": 2', '"n_scenarios": "2"'))
    msg = expect_error(read_scores, p, "must be a non-negative integer")
    assert "'2' (str)" in msg and "says 2 but" not in msg


@pytest.mark.parametrize("key,value", _swapped(CALIB, CALIB_OK))
def test_calibration_type_swapped_field(key, value, tmp_path):
    p = tmp_path / "c.json"
    p.write_text(json.dumps({**CALIB, key: value}))
    expect_error(read_calibration, p)


def test_calibration_delta_as_text_names_the_key(tmp_path):
    p = tmp_path / "c.json"
    p.write_text(json.dumps({**CALIB, "delta": "abc"}))
    msg = expect_error(read_calibration, p, "'delta' must be a number")
    assert "could not convert" not in msg and "mangles" not in msg


def test_duplicated_records(tmp_path):
    d = tmp_path / "d.jsonl"
    lines = dataset_text(2).splitlines(keepends=True)
    d.write_text("".join([*lines, lines[0]]))
    expect_error(read_dataset, d, "d.jsonl:3 repeats scenario 'babyai-val-00000' of line 1")
    s = tmp_path / "s.jsonl"
    lines = scores_text(2).splitlines(keepends=True)
    s.write_text("".join([lines[0].replace('"n_scenarios": 2', '"n_scenarios": 3'), *lines[1:], lines[1]]))
    expect_error(read_scores, s, "s.jsonl:4 repeats scenario 's0' of line 2")


def test_dataset_horizon_must_match_and_mission_must_be_text(tmp_path):
    p = tmp_path / "d.jsonl"
    for change, match in (({"horizon": 3}, "horizon 3 != 2 actions"), ({"mission": None}, "'mission'"),
                          ({"mission": " "}, "'mission'"), ({"id": ""}, "'id'"),
                          ({"mission": 42}, "'mission'"), ({"actions": [2, 6]}, "action 6 outside 0..5")):  # fmt: skip
        p.write_text(json.dumps({**DATASET_REC, **change}) + "\n")
        expect_error(read_dataset, p, match)


@pytest.mark.parametrize(
    "text,match",
    [("a: 1\na: 2\n", "'a' appears twice"), ("m:\n  x: 1\n  y: 2\n  x: 3\n", "'x' appears twice"),
     ("!!python/object:os.system x\n", "not valid YAML"), ("- 1\n- 2\n", "mapping at the top level")],
)  # fmt: skip
def test_yaml_duplicate_keys_and_tags(text, match, tmp_path):
    p = tmp_path / "c.yaml"
    p.write_text(text)
    expect_error(read_yaml_mapping, p, match)


def _cli(capsys, *argv: str) -> str:
    assert main(list(argv)) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("cofine: error: "), err
    return err[0]


def test_every_command_refuses_a_binary_input_with_one_line(tmp_path, capsys):
    """The CLI commands through their one reader: exit 2, one line naming the file, no file written."""
    binary = tmp_path / "bin.jsonl"
    binary.write_bytes(gzip.compress(b'{"a": 1}\n'))
    out = tmp_path / "out"
    cases = [
        ("data", "stats", str(binary)),
        ("score", str(binary), "--out", str(out / "s.jsonl"), "--model", "tiny"),
        ("calibrate", str(binary), "--out", str(out / "c.json")),
        ("evaluate", str(binary), "--cal-scores", str(binary)),
        ("train", str(binary), "--out", str(out / "run")),
        ("train", "--train", str(binary), "--cal", str(binary), "--out", str(out / "run"), "--model", "tiny"),
        ("experiment", str(tmp_path / "bin.yaml")),
    ]
    (tmp_path / "bin.yaml").write_bytes(binary.read_bytes())
    for argv in cases:
        assert "gzip" in _cli(capsys, *argv), argv
    assert not out.exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bin.jsonl", "bin.yaml"]


def test_overflowing_probabilities_are_an_error_not_a_warning(tmp_path):
    import warnings

    p = tmp_path / "s.jsonl"
    rec = {**SCORES_REC, "probs": [[1e308] * 6, [0, 0, 1, 0, 0, 0]]}
    p.write_text(json.dumps(dict(SCORES_HEAD, n_scenarios=1)) + "\n" + json.dumps(rec) + "\n")
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        expect_error(read_scores, p, "sum to 1")


# ------------------------------------------------- the one JSON parser's limits, through every reader


def _hostile(line: str) -> dict[str, str]:
    """Variants of the JSON object ``line`` that no cofine writer makes: each must be refused."""
    obj = json.loads(line)
    first = next(iter(obj))
    rest = line.strip()[1:]  # after the opening brace
    dup = "{" + json.dumps(first) + ": " + json.dumps(obj[first]) + ", " + rest
    return {
        "deep": '{"zz": ' + "[" * 100_000 + "]" * 100_000 + ", " + rest,
        "deep_object": '{"zz": ' + '{"a": ' * 50_000 + "1" + "}" * 50_000 + ", " + rest,
        "huge_int": '{"zz": ' + "9" * 5000 + ", " + rest,
        "long_int": '{"zz": -' + "1" * 101 + ", " + rest,
        "nan": '{"zz": NaN, ' + rest,
        "infinity": '{"zz": -Infinity, ' + rest,
        "overflow": '{"zz": 1e999, ' + rest,
        "duplicate_key": dup,
        "surrogate": '{"zz": "\\ud800", ' + rest,
        "surrogate_key": '{"\\udfff": 1, ' + rest,
    }


def _episodes_text() -> str:
    step = {"prompt": "Pick?\n0: a\n1: b\nAnswer:", "options": ["a", "b"], "answer": 1}
    return json.dumps({"kind": "cofine-episodes", "schema": 1}) + "\n" + json.dumps(
        {"id": "e0", "group": "g", "steps": [step]}) + "\n"


def _log_text() -> str:
    from cofine.planner.interventions import KIND_EPISODE

    return json.dumps({"kind": KIND_EPISODE, "run": "r", "scenario": "s", "n_steps": 3, "outcome": "success",
                       "success": True, "n_help_requests": 1, "n_helped": 1}) + "\n"


def _read_log(p):
    from cofine.planner.interventions import read_log

    return read_log(p)


def _read_progress(p):
    from cofine.planner.batch import _load_partial

    return _load_partial(p, {})


def _read_object(p):
    from cofine.io import read_json_object

    return read_json_object(p, "done-marker", "delete it")


def _progress_text() -> str:
    from cofine.planner.batch import PARTIAL_KIND

    return json.dumps({"kind": PARTIAL_KIND, "run": {}}) + "\n" + json.dumps({"env_id": "x", "seed": 1}) + "\n"


JSON_READERS = {  # reader, file name, valid text whose last line is a JSON object
    "dataset": (read_dataset, "d.jsonl", dataset_text(1)),
    "scores": (read_scores, "s.jsonl", scores_text(1)),
    "calibration": (read_calibration, "c.json", json.dumps(CALIB) + "\n"),
    "adapter_meta": READERS["adapter_meta"][:2] + (json.dumps(ADAPTER_META) + "\n",),
    "episodes": (read_episodes, "e.jsonl", _episodes_text()),
    "interventions": (_read_log, "log.jsonl", _log_text()),
    "plan_progress": (_read_progress, "p.jsonl", _progress_text()),
    "json_object": (_read_object, "done.json", json.dumps({"key": "k", "spec": {}}) + "\n"),
}
HOSTILE = list(_hostile('{"a": 1}'))


@pytest.mark.parametrize("kind", JSON_READERS)
def test_valid_json_reads(kind, tmp_path):
    reader, name, text = JSON_READERS[kind]
    (tmp_path / name).write_text(text)
    assert reader(tmp_path / name) is not None


@pytest.mark.parametrize("variant", HOSTILE)
@pytest.mark.parametrize("kind", JSON_READERS)
def test_hostile_json_is_refused_by_every_reader(kind, variant, tmp_path):
    """Deep nesting, huge numbers, NaN/Infinity, a key twice and lone surrogates: one CofineError naming the
    file (and its line), never RecursionError/ValueError, never silently the last value."""
    reader, name, text = JSON_READERS[kind]
    lines = text.splitlines(keepends=True)
    p = tmp_path / name
    p.write_text("".join(lines[:-1]) + _hostile(lines[-1])[variant] + "\n", errors="surrogatepass")
    msg = expect_error(reader, p, "refused|nested too deeply")
    if name.endswith(".jsonl"):
        assert f"{name}:{len(lines)}" in msg, msg


def test_a_key_twice_in_a_calibration_file_names_its_line(tmp_path):
    p = tmp_path / "c.json"
    text = json.dumps(CALIB, indent=1)
    p.write_text(text.replace('"delta": 0.2,', '"delta": 0.2,\n "delta": 0.9,'))
    msg = expect_error(read_calibration, p, "key 'delta' appears twice")
    line = text.splitlines().index(' "delta": 0.2,') + 2
    assert f"at line {line}" in msg, msg


def test_lock_holder_record_that_is_hostile_reads_as_unknown(tmp_path):
    from cofine.locks import _holder_text

    for text in _hostile('{"pid": 1, "host": "h"}').values():
        (tmp_path / ".x.lock").write_text(text, errors="surrogatepass")
        assert _holder_text(tmp_path / ".x.lock") == "a process that has not recorded itself yet"


@pytest.mark.parametrize(
    "text,match",
    [("a: &x [1, 2]\nb: *x\n", "alias"),
     ("a: &a [1,1,1,1,1,1,1,1,1]\nb: &b [*a,*a,*a,*a,*a,*a,*a,*a,*a]\nc: &c [*b,*b,*b,*b,*b,*b,*b,*b,*b]\n", "alias"),
     ("a: " + "[" * 100_000 + "\n", "nested"), ("a: " + "{b: " * 60 + "1" + "}" * 60 + "\n", "nested"),
     ("a: " + "9" * 5000 + "\n", "refused")],
)  # fmt: skip
def test_yaml_alias_bombs_deep_nesting_and_huge_numbers(text, match, tmp_path):
    p = tmp_path / "c.yaml"
    p.write_text(text)
    expect_error(read_yaml_mapping, p, match)


def test_yaml_override_that_is_too_deep_is_an_error():
    from cofine.config import apply_overrides

    with pytest.raises(CofineError, match="nested deeper"):
        apply_overrides({}, ["optim.lr=" + "[" * 10_000])


def test_cli_refuses_deep_json_with_one_line(tmp_path, capsys):
    p = tmp_path / "s.jsonl"
    p.write_text(scores_text(1).splitlines()[0] + "\n" + "[" * 100_000 + "\n")
    assert "nested too deeply" in _cli(capsys, "calibrate", str(p), "--out", str(tmp_path / "c.json"))
    assert not (tmp_path / "c.json").exists()


@pytest.mark.parametrize("qhat", ["NaN", "Infinity", "-Infinity", "1e999", "0.5", "-0.8", "1.8"])
def test_calibration_qhat_must_be_finite_and_one_minus_delta(qhat, tmp_path):
    p = tmp_path / "c.json"
    p.write_text(json.dumps(CALIB).replace('"qhat": 0.8', f'"qhat": {qhat}'))
    expect_error(read_calibration, p, "refused|1 - delta")


def test_calibration_full_sets_qhat_one_delta_zero_reads(tmp_path):
    p = tmp_path / "c.json"
    p.write_text(json.dumps({**CALIB, "delta": 0.0, "qhat": 1.0, "full_sets": True, "k": 11}))
    assert read_calibration(p)[0].qhat == 1.0


def test_no_writer_writes_nan(tmp_path):
    from cofine.io import atomic_write_json, write_jsonl

    for write in (lambda p: atomic_write_json(p, {"qhat": float("nan")}),
                  lambda p: write_jsonl(p, [{"x": [1.0, float("inf")]}])):  # fmt: skip
        with pytest.raises(CofineError, match="NaN or Infinity"):
            write(tmp_path / "out.json")
        assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("eid", ["CartPole-v1", "cofine/MiniCity-GoTo-v0", "cofine/BabyAI-PickUp-v0",
                                 "cofine/BabyAI-v0", "BabyAI-GoTo-v0"])  # fmt: skip
def test_dataset_env_id_must_be_cofines_env_of_the_record(eid, tmp_path):
    p = tmp_path / "d.jsonl"
    p.write_text(json.dumps({**DATASET_REC, "env_id": eid}) + "\n")
    expect_error(read_dataset, p, "'env_id'")


def test_dataset_lone_surrogate_in_mission_or_percept(tmp_path):
    p = tmp_path / "d.jsonl"
    for old, new in (('"go to the red ball"', '"go to the \\ud800 ball"'), ('"red ball"', '"red \\udc00"')):
        p.write_text(dataset_text(1).replace(old, new, 1))
        expect_error(read_dataset, p, "lone UTF-16 surrogate")


def test_plan_refuses_a_dataset_env_id_that_is_not_cofines(tmp_path, capsys):
    (tmp_path / "cp.jsonl").write_text(json.dumps({"env_id": "CartPole-v1", "seed": 1}) + "\n")
    (tmp_path / "c.json").write_text(json.dumps(CALIB))
    msg = _cli(capsys, "plan", "--dataset", str(tmp_path / "cp.jsonl"), "--oracle", "--model", "tiny",
               "--calibration", str(tmp_path / "c.json"))  # fmt: skip
    assert "'CartPole-v1' is not one of cofine's environments" in msg


@pytest.mark.parametrize(
    "text,match",
    [("1: a\nzz: b\n", "unknown config key"), ("optim:\n  lr: .nan\n", "finite number"),
     ("optim:\n  lr: nan\n", "finite number"), ("optim:\n  lr: -.inf\n", "finite number"),
     ("optim:\n  lr: 1.0e+999\n", "finite number"), ("optim:\n  lr: " + "9" * 400 + "\n", "finite number")],
)  # fmt: skip
def test_train_config_values_that_are_not_settings(text, match, tmp_path):
    from cofine.training import load_train_config

    p = tmp_path / "c.yaml"
    p.write_text(text)
    with pytest.raises(CofineError, match=match):
        load_train_config(p)


def test_experiment_folder_whose_config_is_nan(tmp_path, capsys):
    out = tmp_path / "exp"
    out.mkdir()
    (out / "experiment.json").write_text('{"kind": "cofine-experiment", "config": NaN}')
    assert "NaN" in _cli(capsys, "experiment", "smoke", "--out", str(out))


@pytest.mark.parametrize("config", ["7", '"x"', "[1]", "null"])
def test_experiment_folder_whose_config_is_not_a_mapping(config, tmp_path, capsys):
    out = tmp_path / "exp"
    out.mkdir()
    (out / "experiment.json").write_text('{"kind": "cofine-experiment", "config": ' + config + "}")
    assert "holds no config mapping" in _cli(capsys, "experiment", "smoke", "--out", str(out))


def test_plan_progress_file_that_is_not_utf8(tmp_path):
    p = tmp_path / "p.jsonl"
    p.write_bytes(_progress_text().encode() + b"\xff\xfe\n")
    expect_error(_read_progress, p, "not UTF-8")
