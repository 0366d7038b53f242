"""The planner on the real minigrid simulator: SimRobot, the advising BabyAIBot oracle, rendering, resume."""

from __future__ import annotations

import json

import gymnasium
import numpy as np
import pytest
from PIL import Image

import cofine.envs  # noqa: F401  (registers the ids)
from cofine.envs.expert import PlanRejected, expert_actions
from cofine.errors import CofineError
from cofine.planner import BotExpert, OracleHelper, SimRobot, run_episode
from cofine.planner.batch import run_scenarios
from cofine.planner.render import save_gif, save_pngs

ENV = "cofine/BabyAI-v0"


def uniform(prompts):
    return np.full((len(prompts), 6), 1 / 6)  # (N, 6): with δ = 0.1 every set is the full action set


def test_simrobot_observe_and_execute():
    robot = SimRobot(ENV, 3)
    obs = robot.observe()
    assert obs.mission == robot.env.unwrapped.mission and robot.family in cofine.envs.FAMILIES
    assert all(len(p) == 3 for p in obs.percepts) and obs.as_step()["carrying"] is None
    res = robot.execute(1)  # turn right
    assert not res.done and not res.success
    with pytest.raises(ValueError):
        robot.execute(6)
    with pytest.raises(CofineError, match="unknown environment"):
        SimRobot("cofine/Nope-v0", 0)


def test_oracle_with_full_sets_reproduces_the_expert_plan():
    checked = 0
    for seed in range(12):
        try:
            plan = expert_actions(gymnasium.make(ENV), seed, 64)
        except PlanRejected:
            continue
        robot = SimRobot(ENV, seed)
        ep = run_episode(robot, uniform, 0.1, OracleHelper(), expert=BotExpert(robot.env))
        assert ep.outcome == "success", seed
        assert [s.action for s in ep.steps] == plan and ep.n_help == len(plan)
        assert all(s.prediction_set == list(range(6)) for s in ep.steps)
        checked += 1
    assert checked >= 8


def test_oracle_expert_replans_after_a_wrong_singleton():
    def first_step_turn_left(prompts):
        out = uniform(prompts)
        for i, p in enumerate(prompts):
            if "Step: 1\n" in p:
                out[i] = [0.9, 0.02, 0.02, 0.02, 0.02, 0.02]  # C = {turn left}, executed without help
        return out

    outcomes = []
    for seed in range(10):
        robot = SimRobot(ENV, seed)
        ep = run_episode(robot, first_step_turn_left, 0.1, OracleHelper(), expert=BotExpert(robot.env))
        assert ep.steps[0].decision == "auto" and ep.steps[0].action == 0
        outcomes.append(ep.outcome)
    assert outcomes.count("success") >= 8  # the bot in advising mode recovers from the detour


def test_render_gif_and_pngs(tmp_path):
    robot = SimRobot(ENV, 4, render=True)
    ep = run_episode(robot, uniform, 0.1, OracleHelper(), expert=BotExpert(robot.env), max_steps=3)
    assert len(ep.frames) == len(ep.steps) + 1  # one per decision + the final state
    gif = save_gif(ep, tmp_path / "ep.gif")
    with Image.open(gif) as im:
        assert im.n_frames == len(ep.frames) and im.width >= 256 and im.height > 256
    pngs = save_pngs(ep, tmp_path / "frames")
    assert [p.name for p in pngs] == [f"step_{k:03d}.png" for k in range(len(ep.frames))]
    # the caption panel under the grid is not blank
    img = np.asarray(Image.open(pngs[0]).convert("L"))
    assert (img[260:] < 128).any()
    caption = ep.frames[0][1]
    assert caption[0] == ep.mission and "C(t) = {0 turn left" in caption[1] and "helper chose" in caption[2]


def test_run_scenarios_resumes_after_a_kill(tmp_path):
    scen = [(ENV, s) for s in range(5)]
    key = {"run": 1}
    progress = tmp_path / "p.partial.jsonl"
    seen = []

    def kill_after_three(ep):
        seen.append(ep.seed)
        if len(seen) == 3:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        run_scenarios(
            scen,
            uniform,
            0.1,
            batch_episodes=2,
            progress_path=progress,
            run_key=key,
            on_episode=kill_after_three,
        )
    lines = progress.read_text().splitlines()
    assert len(lines) == 1 + 4  # header + two chunks of two (the chunk was saved before the callback)
    progress.write_text(progress.read_text() + '{"env_id": "cofine/BabyAI-v0", "se')  # torn line from a kill
    again = []
    eps = run_scenarios(
        scen,
        uniform,
        0.1,
        batch_episodes=2,
        progress_path=progress,
        run_key=key,
        on_episode=lambda e: again.append(e.seed),
    )
    assert again == [4] and [e.seed for e in eps] == [0, 1, 2, 3, 4]
    fresh = run_scenarios(scen, uniform, 0.1, batch_episodes=5)
    assert [e.to_dict() for e in eps] == [e.to_dict() for e in fresh]
    assert all(json.loads(line) for line in progress.read_text().splitlines())
    with pytest.raises(CofineError, match="different run"):
        run_scenarios(scen, uniform, 0.1, progress_path=progress, run_key={"run": 2})


def test_simrobot_is_a_task_of_the_generic_loop_with_the_same_episodes():
    from cofine.actions import ACTIONS
    from cofine.planner import Task, run_task
    from cofine.prompts import build_prompt

    robot = SimRobot(ENV, 5, style="compact", expert=True)
    assert isinstance(robot, Task) and tuple(robot.options) == ACTIONS
    obs = robot.observe()
    assert robot.prompt == build_prompt(obs.mission, obs.as_step(), [], 0, "compact")
    ep = run_task(robot, lambda prompts, num_options: uniform(prompts), 0.1, OracleHelper())
    other = SimRobot(ENV, 5)
    legacy = run_episode(other, uniform, 0.1, OracleHelper(), style="compact", expert=BotExpert(other.env))
    assert ep.outcome == "success" and ep.to_dict() == legacy.to_dict()
    assert (
        robot.done and robot.success and [s.expert_action for s in ep.steps] == [s.action for s in ep.steps]
    )
    robot.reset()  # back to the scenario's start, with a fresh expert
    assert not robot.done and robot.prompt == SimRobot(ENV, 5, style="compact").prompt
    again = run_task(robot, lambda prompts, num_options: uniform(prompts), 0.1, OracleHelper())
    assert again.to_dict() == ep.to_dict()
