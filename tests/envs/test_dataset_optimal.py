"""Datasets carry O(t) (schema 2): both experts, the same scenarios, the reader's checks, schema 1 files,
and `cofine data generate --expert`."""

from __future__ import annotations

import json

import pytest

from cofine.cli.main import main
from cofine.envs.dataset import generate_dataset
from cofine.envs.dataset_file import (
    SCHEMA,
    check_record,
    has_optimal_sets,
    read_dataset,
    require_optimal_sets,
)
from cofine.errors import CofineError


@pytest.fixture(scope="module")
def both():
    bot, _ = generate_dataset("babyai", "val", 12, seed=3, workers=1, progress=False)
    opt, _ = generate_dataset("babyai", "val", 12, seed=3, workers=1, progress=False, expert="optimal")
    return bot, opt


def test_both_experts_label_the_same_scenarios_and_every_step_has_its_optimal_set(both) -> None:
    bot, opt = both
    assert [r["seed"] for r in bot] == [r["seed"] for r in opt]
    for b, o in zip(bot, opt, strict=True):
        assert b["schema"] == o["schema"] == SCHEMA
        assert (b["expert"], o["expert"]) == ("bot", "optimal")
        assert b["bot_horizon"] == b["horizon"] == o["bot_horizon"] >= o["horizon"]
        assert b["steps"][0]["to_go"] == o["horizon"]  # d(s0) is the optimal plan's length
        for t, (a, step) in enumerate(zip(o["actions"], o["steps"], strict=True)):
            assert a in step["optimal"] and step["to_go"] == o["horizon"] - t
        assert b["steps"][0]["percepts"] == o["steps"][0]["percepts"]  # the same start state
    assert any(b["horizon"] > o["horizon"] for b, o in zip(bot, opt, strict=True)) or all(
        a in s["optimal"] for b in bot for a, s in zip(b["actions"], b["steps"], strict=True))


def test_bot_labels_keep_the_bot_actions_of_before(both) -> None:
    """The default labels are the bot's plan, checked by replay, exactly as before O(t) was added."""
    from cofine.envs.expert import solve

    bot, _ = both
    for r in bot[:4]:
        assert r["actions"] == solve(r["env_id"], r["seed"])[0]


def test_reader_checks_the_optimal_fields(both, tmp_path) -> None:
    bot, opt = both
    for rec in bot + opt:
        check_record(rec, "x")
    bad = json.loads(json.dumps(opt[0]))
    bad["steps"][0]["optimal"] = [a for a in range(6) if a != bad["actions"][0]][:1]
    with pytest.raises(CofineError, match="not a shortest plan"):
        check_record(bad, "f:1")
    bad = json.loads(json.dumps(bot[0]))
    bad["steps"][0]["optimal"] = []
    with pytest.raises(CofineError, match="optimal set"):
        check_record(bad, "f:1")
    bad = json.loads(json.dumps(bot[0]))
    bad["steps"][0]["to_go"] = bad["horizon"] + 1
    with pytest.raises(CofineError, match="to_go"):
        check_record(bad, "f:1")
    bad = json.loads(json.dumps(bot[0]))
    bad["expert"] = "oracle"
    with pytest.raises(CofineError, match="expert"):
        check_record(bad, "f:1")


def test_schema_1_files_are_read_and_refused_where_o_t_is_needed(both, tmp_path) -> None:
    bot, _ = both
    old = []
    for r in bot:
        r1 = {k: v for k, v in r.items() if k not in ("expert", "bot_horizon")}
        r1["schema"] = 1
        r1["steps"] = [{"percepts": s["percepts"], "carrying": s["carrying"]} for s in r["steps"]]
        old.append(r1)
    path = tmp_path / "old.jsonl"
    path.write_text("".join(json.dumps(r) + "\n" for r in old))
    records = read_dataset(path)
    assert len(records) == len(bot) and not has_optimal_sets(records)
    with pytest.raises(CofineError, match="schema 1, without the optimal sets"):
        require_optimal_sets(records, str(path), "this")
    future = dict(old[0], schema=3)
    path.write_text(json.dumps(future) + "\n")
    with pytest.raises(CofineError, match="schema 3"):
        read_dataset(path)


def test_data_generate_expert_flag(tmp_path, capsys) -> None:
    out = tmp_path / "v.jsonl"
    argv = ["data", "generate", "--distribution", "minicity", "--split", "val", "--n", "4", "--workers", "1",
            "--no-progress", "--out", str(out)]
    assert main([*argv, "--expert", "optimal"]) == 0
    recs = read_dataset(out)
    assert {r["expert"] for r in recs} == {"optimal"}
    meta = json.loads((tmp_path / "v.jsonl.meta.json").read_text())
    assert meta["config"]["expert"] == "optimal"
    assert "optimal expert's labels" in capsys.readouterr().out
    assert main([*argv, "--out", str(tmp_path / "b.jsonl")]) == 0
    assert {r["expert"] for r in read_dataset(tmp_path / "b.jsonl")} == {"bot"}  # the default
    bad = tmp_path / "x.jsonl"
    assert main([*argv[:-1], str(bad), "--expert", "oracle"]) == 2
    err = capsys.readouterr().err
    assert "cofine: error: --expert: unknown expert 'oracle'; choose bot or optimal" in err and not bad.exists()
