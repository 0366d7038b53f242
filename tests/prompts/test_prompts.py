"""Prompt layout (Appendix A), golden prompts for fixed (env_id, seed, t), style registry."""

from __future__ import annotations

from pathlib import Path

import pytest

from cofine.actions import ACTIONS
from cofine.envs.expert import solve
from cofine.errors import CofineError
from cofine.prompts import PROMPT_END, build_prompt, check_style, prompt_styles, scenario_prompts

DATA = Path(__file__).parent / "data"

GOLDEN = [
    ("cofine/BabyAI-PickUpThenGoTo-v0", 20000200, 13, "paper", "golden_prompt_paper.txt"),
    ("cofine/BabyAI-PickUpThenGoTo-v0", 20000200, 13, "compact", "golden_prompt_compact.txt"),
    ("cofine/MiniCity-PutNext-v0", 7, 2, "paper", "golden_prompt_minicity.txt"),
]


@pytest.mark.parametrize("env_id, seed, t, style, golden", GOLDEN)
def test_golden_prompt(env_id, seed, t, style, golden):
    actions, steps, env = solve(env_id, seed)
    prompt = build_prompt(env.unwrapped.mission, steps[t], actions[:t], t, style)
    assert prompt == (DATA / golden).read_text(encoding="utf-8")


def test_layout_and_history():
    step = {"percepts": [["wall", -1, 0], ["red ball", 2, 1]], "carrying": None}
    p = build_prompt("go to the red ball", step, [1, "go forward"], 2)
    head = "Select an action by its corresponding number:\n" + "".join(
        f"{i}: {a}\n" for i, a in enumerate(ACTIONS)
    )
    assert p.startswith(
        head + "\nGoal of the agent: go to the red ball\n\nObservation: You see a wall 1 step back."
    )
    assert "\n\nPrevious Steps: turn right, go forward\n\nStep: 3\n\n" in p
    assert p.endswith(PROMPT_END) and PROMPT_END.endswith("Action:")
    first = build_prompt("go to the red ball", step, [], 0)
    assert "\n\nPrevious Steps:\n\nStep: 1\n\n" in first


def test_scenario_prompts_follow_the_record():
    actions, steps, env = solve("cofine/BabyAI-PutNext-v0", 5)
    record = {"mission": env.unwrapped.mission, "actions": actions, "steps": steps}
    prompts = scenario_prompts(record, "compact")
    assert len(prompts) == len(actions)
    for t, p in enumerate(prompts):
        assert f"Step: {t + 1}\n" in p
        history = ", ".join(ACTIONS[a] for a in actions[:t])
        assert f"Previous Steps:{' ' + history if history else ''}\n" in p
    assert len(set(prompts)) == len(prompts)


def test_style_registry():
    assert prompt_styles()[0] == "paper" and "compact" in prompt_styles()
    assert check_style("compact") == "compact"
    with pytest.raises(CofineError, match="unknown prompt style 'fancy'; choose one of paper, compact"):
        check_style("fancy")
    with pytest.raises(CofineError):
        build_prompt("go to the red ball", {"percepts": [], "carrying": None}, [], 0, style="fancy")


def test_compact_is_much_shorter():
    actions, steps, env = solve("cofine/BabyAI-GoTo-v0", 3)
    record = {"mission": env.unwrapped.mission, "actions": actions, "steps": steps}
    for paper, compact in zip(scenario_prompts(record), scenario_prompts(record, "compact"), strict=True):
        assert len(compact) < 0.5 * len(paper)
