"""`cofine plan` end to end with the tiny random-weight model (real tokenizer) and the real simulator."""

from __future__ import annotations

import json

import numpy as np
import pytest

import cofine.scoring
from cofine.cli.main import main
from cofine.planner import OracleHelper, SimRobot, run_episodes, summarize
from cofine.planner.helpers import BotExpert

GOTO = "cofine/BabyAI-GoTo-v0"
SHORT = (34, 41)  # seeds whose expert plans are 2 steps long: keeps the tiny-model runs quick


@pytest.fixture
def make_calib(tmp_path, make_scores):
    """Factory: a CALIB.json from a synthetic scores file of n scenarios."""

    def _calib(n, model="tiny:0", alpha="0.05"):
        scores = make_scores(tmp_path / f"cal-{n}.jsonl", n, model=model)
        out = tmp_path / f"calib-{n}-{model.replace(':', '_')}.json"
        assert main(["calibrate", str(scores), "--alpha", alpha, "--out", str(out)]) == 0
        return out

    return _calib


def test_tiny_model_in_closed_loop(tiny):
    scorer = cofine.scoring.Scorer(tiny, progress=False)
    robots = [SimRobot(GOTO, s) for s in SHORT]
    eps = run_episodes(
        robots, scorer.score_prompts, 0.0, OracleHelper(), experts=[BotExpert(r.env) for r in robots]
    )
    for ep in eps:
        probs = np.array([s.probs for s in ep.steps])  # (H, 6)
        assert np.allclose(probs.sum(axis=1), 1.0, atol=1e-3) and (probs >= 0).all()
        assert ep.outcome == "success" and ep.n_help == len(ep.steps)  # δ = 0: full sets, oracle chooses
    # δ above every score: empty sets, the robot halts at once
    eps = run_episodes([SimRobot(GOTO, SHORT[0])], scorer.score_prompts, 1.01, OracleHelper())
    assert eps[0].outcome == "empty_set" and summarize(eps)["empty_step_rate"] == 1.0


def test_cofine_plan_cli_oracle_many_seeds(tmp_path, monkeypatch, capsys, tiny, make_calib):
    monkeypatch.setattr(cofine.scoring, "load_model", lambda *a, **k: tiny)
    calib = make_calib(10)  # D=10 < 19: k > D, δ = 0, every set is full
    out, gif = tmp_path / "plan.json", tmp_path / "ep.gif"
    dataset = tmp_path / "scen.jsonl"
    dataset.write_text("".join(json.dumps({"id": f"x{s}", "env_id": GOTO, "seed": s}) + "\n" for s in SHORT))
    argv = ["plan", "--calibration", str(calib), "--model", "tiny", "--oracle", "--dataset", str(dataset)]
    assert main([*argv, "--out", str(out), "--gif", str(gif)]) == 0
    text = capsys.readouterr().out
    assert "closed loop over 2 episode(s): success 100.0%, help rate 100.0%" in text
    res = json.loads(out.read_text())
    assert res["kind"] == "cofine-plan" and res["delta"] == 0.0 and res["model"] == "tiny:0"
    assert [e["seed"] for e in res["episodes"]] == list(SHORT)
    assert [e["n_steps"] for e in res["episodes"]] == [2, 2]
    assert res["summary"]["success_rate"] == 1.0 and res["summary"]["set_size"] == 6.0
    assert all((tmp_path / f"ep-{s}.gif").exists() for s in SHORT)
    assert not (tmp_path / "plan.json.partial.jsonl").exists()
    # the same again refuses to overwrite, then --overwrite works
    assert main([*argv, "--out", str(out)]) == 2
    assert "--overwrite" in capsys.readouterr().err


def test_cofine_plan_cli_single_episode_prints_steps(tmp_path, monkeypatch, capsys, tiny, make_calib):
    monkeypatch.setattr(cofine.scoring, "load_model", lambda *a, **k: tiny)
    calib = make_calib(10)
    frames = tmp_path / "frames"
    capsys.readouterr()
    argv = ["plan", "--calibration", str(calib), "--model", "tiny", "--oracle", "--family", "GoTo", "--seed", "55"]
    assert main([*argv, "--frames", str(frames)]) == 0
    text = capsys.readouterr().out
    assert f"[{GOTO} seed 55] t=0" in text and "asked helper ->" in text and "GoTo: success, 2 steps" in text
    assert (frames / "step_000.png").exists()


def test_cofine_plan_asks_the_person_at_the_terminal(tmp_path, monkeypatch, capsys, tiny, make_calib):
    monkeypatch.setattr(cofine.scoring, "load_model", lambda *a, **k: tiny)
    calib = make_calib(10)  # δ = 0: every set is full, so the person is asked at once
    answers = iter(["9", "1", "none"])
    monkeypatch.setattr("builtins.input", lambda prompt: next(answers))
    out = tmp_path / "plan.json"
    argv = ["plan", "--calibration", str(calib), "--model", "tiny", "--family", "GoTo", "--seed", "55"]
    assert main([*argv, "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert "Episode 1 of 1, step 1: the planner is not sure" in text and "please type one of 0/1/2/3/4/5" in text
    assert "Stop the whole run" not in text  # the only episode: "none" ends the run anyway
    # the scene before each question: grid, robot, legend, actions so far, the set with confidences
    assert text.count("0 1 2 3 4 5 6 7") == 2 and "= the robot at column 1, row 4, facing south" in text
    rows = [ln.split()[0] for ln in text.splitlines() if ln.startswith("  ") and ln[2:4].strip().isdigit()]
    assert rows == [str(y) for y in range(8)] * 2  # each grid row headed by its number, as the caption counts
    assert "= red ball (" in text and "actions so far (1): turn right" in text
    assert text.count("* 0: turn left") == 2
    ep = json.loads(out.read_text())["episodes"][0]
    assert [s["decision"] for s in ep["steps"]] == ["help", "halt"] and ep["steps"][0]["action"] == 1
    assert ep["outcome"] == "helper_halted"
    expert = ep["steps"][0]["expert_action"]  # run alongside for the log, never printed to the person
    assert expert is not None and "expert" not in text.split("interventions of this run")[0].lower()
    # every answer went to the interventions log beside --out (the default), with the expert's action
    log = tmp_path / "plan.interventions.jsonl"
    lines = [json.loads(x) for x in log.read_text().splitlines()]
    assert [x["kind"] for x in lines] == ["cofine-intervention"] * 2 + ["cofine-episode"]
    first, second, episode = lines
    assert first["outcome"] == "chose" and first["choice"] == 1 and first["in_set"] is True
    assert first["expert_action"] == expert and first["agrees_with_expert"] == (expert == 1)
    assert first["prediction_set"] == list(range(6)) and len(first["probs"]) == 6 and first["step"] == 0
    assert first["env_id"] == GOTO and first["seed"] == 55 and first["scenario"] == f"{GOTO}:55"
    assert first["source"] == "terminal" and first["response_s"] >= 0
    assert second["outcome"] == "halted" and second["choice"] is None and second["step"] == 1
    assert (
        episode["outcome"] == "helper_halted" and episode["n_steps"] == 2 and episode["n_help_requests"] == 2
    )
    assert "help rate: 100.0% (2 help requests of 2 decisions)" in text
    # the summary from the log alone
    assert main(["interventions", str(log), "--out", str(tmp_path / "sum.json")]) == 0
    text = capsys.readouterr().out
    assert "answers: 2 (1 chosen, 1 halted, 0 abandoned)" in text and "outside the set: 0.0%" in text
    summary = json.loads((tmp_path / "sum.json").read_text())["summary"]
    assert summary["help_rate"] == 1.0 and summary["expert_agreement"] == float(expert == 1)
    assert summary["runs"] == [first["run"]]


def test_interventions_cli_bad_input(tmp_path, capsys):
    other = tmp_path / "other.jsonl"
    other.write_text('{"kind": "cofine-scores"}\n')
    good = tmp_path / "log.jsonl"
    good.write_text(
        '{"kind": "cofine-episode", "run": "r1", "outcome": "success", "success": true, '
        '"n_steps": 3, "n_help_requests": 1}\n'
    )
    (tmp_path / "calib.json").write_text('{\n  "kind": "cofine-calibration"\n}\n')
    (tmp_path / "empty.jsonl").write_text("")
    cases = [
        ([str(tmp_path / "none.jsonl")], "does not exist"),
        ([str(tmp_path / "empty.jsonl")], "is empty"),
        ([str(other)], "is not an interventions log line"),
        ([str(tmp_path / "calib.json")], "calib.json:1 is not valid JSON; give an interventions log"),
        ([str(good), "--run", "r2"], "no lines of run 'r2'"),
    ]
    for argv, match in cases:
        assert main(["interventions", *argv]) == 2, argv
        err = capsys.readouterr().err
        assert err.startswith("cofine: error:") and match in err, (argv, err)
    assert main(["interventions", str(good), "--run", "r1"]) == 0
    assert "help rate: 33.3% (1 help requests of 3 decisions)" in capsys.readouterr().out


def test_cofine_plan_refuses_a_calibration_for_another_model_before_the_weights_load(
    tmp_path, monkeypatch, capsys, make_calib
):
    def no_weights(*a, **k):
        raise AssertionError("the weights were loaded before the calibration was checked")

    monkeypatch.setattr(cofine.scoring, "load_model", no_weights)
    calib = make_calib(10, model="tiny:1")
    log = tmp_path / "run" / "interventions.jsonl"
    capsys.readouterr()
    argv = ["plan", "--calibration", str(calib), "--model", "tiny", "--web", "--port", "0"]
    assert main([*argv, "--interventions", str(log)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("cofine: error: calibration") and err.count("\n") == 1
    assert "model 'tiny:1' vs requested 'tiny:0'" in err and "--allow-mismatch" in err
    assert not log.parent.exists()  # refused before the log (and the port) were opened
    # an adapter is compared by the identity of its files, also without loading it
    adapter = tmp_path / "adapter"
    adapter.mkdir()
    (adapter / "adapter_model.safetensors").write_bytes(b"weights")
    assert main(["plan", "--calibration", str(make_calib(10)), "--model", "tiny", "--adapter", str(adapter)]) == 2
    assert "adapter None vs requested 'adapter:adapter@" in capsys.readouterr().err


def test_plan_identity_check_uses_the_calibration_file_rule(capsys):
    from cofine.cli.plan import _check_identity
    from cofine.errors import CofineError

    now = {"model": "tiny:0", "adapter": None}
    same = {"model": "tiny:0", "adapter": None, "prompt_style": None}  # a calibration without a style fits any
    _check_identity(same, now, "compact", "c.json", allow=False)
    with pytest.raises(CofineError, match="model None vs requested 'tiny:0'"):  # a record without "model"
        _check_identity({"adapter": None}, now, "paper", "c.json", allow=False)
    other = {**same, "adapter": "adapter:a@1", "prompt_style": "paper"}
    _check_identity(other, now, "compact", "c.json", allow=True)
    err = capsys.readouterr().err
    assert "adapter 'adapter:a@1' vs requested None; prompt_style 'paper' vs requested 'compact'" in err
    assert "(allowed by --allow-mismatch)" in err


def test_cofine_plan_bad_input(tmp_path, capsys, make_calib):
    calib = make_calib(10)
    capsys.readouterr()
    cases = [
        (["--calibration", str(tmp_path / "none.json")], "does not exist"),
        (["--calibration", str(calib), "--n", "0"], "--n 0"),
        (["--calibration", str(calib), "--distribution", "mars"], "unknown distribution"),
        (["--calibration", str(calib), "--family", "Fly"], "unknown mission family"),
        (["--calibration", str(calib), "--style", "poetic"], "unknown prompt style"),
        (["--calibration", str(calib), "--max-steps", "0"], "--max-steps"),
        (["--calibration", str(calib), "--dataset", str(tmp_path / "nope.jsonl")], "does not exist"),
        (["--calibration", str(calib), "--web", "--oracle"], "drop --oracle"),
        (["--calibration", str(calib), "--web", "--abandon-after", "0"], "--abandon-after 0"),
        (["--calibration", str(calib), "--web", "--host", "0.0.0.0"], "--allow-remote"),
        (["--calibration", str(calib), "--web", "--port", "70000"], "--port 70000"),
        (["--calibration", str(calib), "--interventions", str(calib)], "not a cofine interventions log"),
    ]
    for extra, match in cases:
        assert main(["plan", "--model", "tiny", *extra]) == 2, extra
        err = capsys.readouterr().err
        assert err.startswith("cofine: error:") and match in err, (extra, err)


def test_plan_dataset_listing_a_scenario_twice_is_refused(tmp_path, capsys, make_calib):
    dataset = tmp_path / "dup.jsonl"
    dataset.write_text("".join(json.dumps({"id": f"x{i}", "env_id": GOTO, "seed": 5}) + "\n" for i in range(2)))
    argv = ["plan", "--calibration", str(make_calib(10)), "--model", "tiny", "--oracle", "--dataset", str(dataset)]
    assert main(argv) == 2
    assert f"lists scenario ('{GOTO}', 5) twice" in capsys.readouterr().err


def test_none_offers_to_stop_the_run_and_the_same_command_resumes(tmp_path, monkeypatch, capsys, tiny, make_calib):
    monkeypatch.setattr(cofine.scoring, "load_model", lambda *a, **k: tiny)
    calib = make_calib(10)  # δ = 0: every set is full
    out = tmp_path / "plan.json"
    argv = ["plan", "--calibration", str(calib), "--model", "tiny", "--family", "GoTo", "--seed", "34", "--n", "2"]
    answers = iter(["none", "y"])  # halt episode 1, then yes: stop the run
    monkeypatch.setattr("builtins.input", lambda prompt: next(answers))
    capsys.readouterr()
    assert main([*argv, "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert "Episode 1 of 2, step 1: the planner is not sure" in text
    assert "'none' stops the robot in this episode only; episode 2 follows" in text
    assert "stopped at your request after episode 1 of 2; episode 2 was not run" in text
    assert "Episode 2 of 2" not in text and not out.exists()
    assert "answers: 1 (0 chosen, 1 halted, 0 abandoned)" in text
    # the same command resumes with episode 2, which knows it is episode 2 of 2
    answers = iter(["none"])
    assert main([*argv, "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert "Episode 2 of 2, step 1" in text and "Episode 1 of 2" not in text and "Stop the whole run" not in text
    res = json.loads(out.read_text())
    assert [(e["seed"], e["outcome"]) for e in res["episodes"]] == [(34, "helper_halted"), (35, "helper_halted")]
