"""TextWorld as a cofine domain: three tiny games generated once, replayed, scored, calibrated, played, trained on."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from cofine.errors import CofineError
from cofine.labels import MAX_OPTIONS
from cofine.textworld.play import step_options

CHALLENGES = ["treasure", "cooking"]  # games 0, 2: treasure hunts (fast to make); game 1: a cooking game


def test_options_hold_the_expert_at_a_seeded_shuffled_position_and_the_cap():
    admissible = [f"cmd {i:02d}" for i in range(40)]
    positions = []
    for seed in range(200):
        options, answer, cut = step_options(admissible, "cmd 07", seed, 0)
        assert cut and len(options) == MAX_OPTIONS and options[answer] == "cmd 07" and len(set(options)) == MAX_OPTIONS
        assert set(options) <= set(admissible)
        positions.append(answer)
    assert step_options(admissible, "cmd 07", 3, 1) == step_options(list(reversed(admissible)), "cmd 07", 3, 1)
    assert step_options(admissible, "cmd 07", 3, 1) != step_options(admissible, "cmd 07", 3, 2)  # seeded by step
    counts = np.bincount(positions, minlength=MAX_OPTIONS)
    assert counts.max() < 30 and (counts > 0).sum() > 20  # ~uniform over the 26 positions, not first
    few, answer, cut = step_options(["look", "go east", "take key"], "take key", 1, 0)
    assert not cut and sorted(few) == ["go east", "look", "take key"] and few[answer] == "take key"
    with pytest.raises(CofineError, match="only admissible command"):
        step_options(["look"], "look", 1, 0)


@pytest.fixture(scope="module")
def games(tmp_path_factory):
    pytest.importorskip("textworld")
    from cofine.textworld import generate_textworld

    cache = tmp_path_factory.mktemp("twcache")
    lines, stats = generate_textworld("val", 3, challenges=CHALLENGES, workers=2, progress=False, cache=cache)
    return lines, stats, cache


def test_three_games_replay_to_success_from_their_episodes(games):
    from cofine.textworld import GameSpec, game_file
    from cofine.textworld.play import start

    lines, stats, cache = games
    assert [line["group"] for line in lines] == ["treasure", "cooking", "treasure"]
    assert stats["n"] == 3 and stats["steps"] == sum(len(line["steps"]) for line in lines)
    for line in lines:
        path, cached = game_file(GameSpec.from_dict(line["game"]), cache)
        assert cached
        env = start(path)
        state = env.reset()
        for step in line["steps"]:
            assert 2 <= len(step["options"]) <= MAX_OPTIONS and "Select a command" in step["prompt"]
            assert all(f": {cmd}\n" in step["prompt"] for cmd in step["options"])
            assert step["prompt"].endswith("Command:")
            state, _, done = env.step(step["options"][step["answer"]])
        assert done and state["won"]
        env.close()
    answers = [s["answer"] for line in lines for s in line["steps"]]
    assert len(set(answers)) > 1 and answers.count(0) < len(answers)  # not first by construction


def test_the_cache_makes_the_same_episodes_and_the_cap_is_reported(games):
    from cofine.textworld import generate_textworld

    lines, stats, cache = games
    again, stats2 = generate_textworld("val", 3, challenges=CHALLENGES, workers=1, progress=False, cache=cache)
    assert again == lines and stats2["games_cached"] == 3
    cut = stats["truncated_steps"]
    assert 0 <= cut <= stats["steps"] and stats["truncated_share"] == round(cut / stats["steps"], 4)
    assert stats["k_max"] <= MAX_OPTIONS and (cut > 0) == (stats["admissible_max"] > MAX_OPTIONS)


def test_score_calibrate_plan_and_train_with_the_tiny_model(games, tiny, tmp_path):
    from cofine.conformal.predictor import ConformalPredictor
    from cofine.episodes import read_episodes
    from cofine.planner import OracleHelper, run_task
    from cofine.scoring import Scorer
    from cofine.textworld import GameSpec, TextWorldTask, write_textworld_episodes
    from cofine.training import train
    from cofine.training.config import load_train_config

    lines, _, cache = games
    write_textworld_episodes(tmp_path / "tw.jsonl", lines)
    episodes = read_episodes(tmp_path / "tw.jsonl")
    scorer = Scorer(tiny, batch_size=8, progress=False)
    tables = scorer.score_episodes(episodes)
    for e, table in zip(episodes, tables, strict=True):
        for t, step in enumerate(e.steps):
            row = table[t]
            assert np.isclose(np.nansum(row), 1.0) and np.isnan(row[step.k:]).all()
    cp = ConformalPredictor(scorer, alpha=0.4).calibrate(episodes, tables)
    assert 0.0 <= cp.delta <= 1.0
    task = TextWorldTask(GameSpec.from_dict(lines[0]["game"]), cache=cache)
    ep = run_task(task, scorer, cp, OracleHelper())
    assert ep.outcome == "success" and task.success
    assert [list(s.options) for s in ep.steps] == [s["options"] for s in lines[0]["steps"]]
    ks = {s.k for e in episodes for s in e.steps}
    assert len(ks) > 1  # K differs between steps, so the batch below mixes them
    cfg = load_train_config(None, ["model.name=tiny", "model.dtype=fp32", f"data.train={tmp_path / 'tw.jsonl'}",
                                   f"data.cal={tmp_path / 'tw.jsonl'}", "optim.epochs=1", "optim.steps_per_epoch=1",
                                   f"optim.batch_size={sum(e.horizon for e in episodes)}", "conformal.K=1",
                                   "conformal.alpha=0.4", "curriculum=null", "progress=false"])
    train(cfg, tmp_path / "run")
    log = [json.loads(x) for x in (tmp_path / "run" / "log.jsonl").read_text().splitlines()]
    assert log and all(np.isfinite(r["loss"]) for r in log if "loss" in r)


def _cli(*args, env=None):
    return subprocess.run([sys.executable, "-m", "cofine.cli.main", *args], capture_output=True, text=True, env=env)


def test_bad_inputs_are_one_line_errors(games, tmp_path, monkeypatch):
    import textworld

    from cofine.textworld import GameSpec, game_file
    from cofine.textworld import play as play_mod

    lines, _, cache = games
    r = _cli("data", "generate", "--distribution", "textworld", "--split", "val", "--n", "1",
             "--families", "dungeon", "--out", str(tmp_path / "x.jsonl"))
    assert r.returncode == 2 and "unknown TextWorld challenge 'dungeon'" in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1
    longest = max(lines, key=lambda line: len(line["steps"]))
    assert len(longest["steps"]) > 1
    spec = GameSpec.from_dict(longest["game"])
    with pytest.raises(CofineError, match="does not succeed within 1 commands") as e:
        play_mod.play_expert(spec, game_file(spec, cache)[0], horizon_cap=1)
    assert "\n" not in str(e.value)

    def broken(game, options):
        raise RuntimeError("Inform 7 failed\nwith details")

    monkeypatch.setattr(textworld.generator, "compile_game", broken)
    with pytest.raises(CofineError, match="does not compile: RuntimeError: Inform 7 failed;") as e:
        game_file(GameSpec("treasure", ("--level", "3"), 123456), tmp_path / "cache")
    assert "\n" not in str(e.value)
    with pytest.raises(CofineError, match="rejects these settings"):
        game_file(GameSpec("treasure", ("--level", "nine"), 1), tmp_path / "cache")

    class Empty:
        def reset(self):
            return {"objective": "win", "admissible_commands": [], "policy_commands": ["look"],
                    "description": "", "inventory": "", "feedback": "", "won": False, "lost": False}

        def close(self):
            pass

    monkeypatch.setattr(play_mod, "start", lambda path: Empty())
    with pytest.raises(CofineError, match="admissible command list is empty"):
        play_mod.play_expert(spec, "game.z8")
