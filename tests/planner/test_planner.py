"""The closed-loop help-asking planner with a fake robot and a fake scorer (no model, no simulator)."""

from __future__ import annotations

import io
import re

import numpy as np
import pytest

from cofine.planner import (
    Episode,
    HelpRequest,
    Observation,
    OracleHelper,
    Robot,
    StepResult,
    TerminalHelper,
    run_episode,
    run_episodes,
    summarize,
)


class LineRobot:
    """A robot whose mission succeeds iff it executes ``plan`` exactly; any other action fails it."""

    def __init__(self, plan: list[int], seed: int = 0, family: str = "GoTo"):
        self.plan, self.seed, self.family, self.env_id = plan, seed, family, "fake/Line-v0"
        self.t, self.executed = 0, []

    def observe(self) -> Observation:
        return Observation(mission=f"mission {self.seed}", percepts=[["wall", 3 - self.t, 0]], carrying=None)

    def execute(self, action: int) -> StepResult:
        self.executed.append(action)
        if action != self.plan[self.t]:
            return StepResult(done=True, success=False)
        self.t += 1
        return StepResult(done=self.t == len(self.plan), success=self.t == len(self.plan), reward=1.0)


class PlanExpert:
    """Stands in for BotExpert: the next action of the robot's plan."""

    def __init__(self, robot: LineRobot):
        self.robot = robot

    def suggest(self, executed):
        return self.robot.plan[self.robot.t] if self.robot.t < len(self.robot.plan) else None


def step_of(prompt: str) -> int:
    return int(re.search(r"Step: (\d+)", prompt).group(1)) - 1


def table_scorer(tables: dict[str, np.ndarray], calls: list):
    """probs for step t of the episode whose mission is in the prompt: tables[mission][t] (6,)."""

    def score(prompts):
        calls.append(list(prompts))
        rows = []
        for p in prompts:
            mission = re.search(r"Goal of the agent: (.*)\n", p).group(1)
            rows.append(tables[mission][step_of(p)])
        return np.array(rows)

    return score


def onehot(a, p=0.9):
    row = np.full(6, (1 - p) / 5)
    row[a] = p
    return row


def test_robot_protocol():
    assert isinstance(LineRobot([0]), Robot)


def test_confident_planner_acts_alone_and_succeeds():
    robot = LineRobot([1, 2, 2, 3])
    calls = []
    score = table_scorer({"mission 0": [onehot(a) for a in robot.plan]}, calls)
    ep = run_episode(robot, score, 0.5, OracleHelper(), expert=PlanExpert(robot))
    assert ep.outcome == "success" and ep.success and ep.n_help == 0
    assert robot.executed == [1, 2, 2, 3]
    assert [s.decision for s in ep.steps] == ["auto"] * 4
    assert [s.prediction_set for s in ep.steps] == [[1], [2], [2], [3]]
    # prompts carry the actions taken so far (Appendix A "Previous Steps")
    last_prompt = calls[-1][0]
    assert "Previous Steps: turn right, go forward, go forward\n" in last_prompt and "Step: 4" in last_prompt
    assert "Previous Steps:\n" in calls[0][0]


def test_oracle_helps_on_ambiguous_sets_and_halts_when_expert_not_in_set():
    plan = [0, 2, 5]
    ambiguous = np.array([0.4, 0.0, 0.4, 0.0, 0.0, 0.2])  # C = {0, 2} at δ = 0.3
    robot = LineRobot(plan)
    ep = run_episode(
        robot,
        table_scorer({"mission 0": [ambiguous, ambiguous, onehot(5)]}, []),
        0.3,
        OracleHelper(),
        expert=PlanExpert(robot),
    )
    assert ep.outcome == "success" and ep.n_help == 2
    assert [(s.decision, s.action, s.expert_action) for s in ep.steps] == [
        ("help", 0, 0),
        ("help", 2, 2),
        ("auto", 5, 5),
    ]

    robot = LineRobot([5, 2])  # expert action 5 is not in {0, 2}
    ep = run_episode(
        robot, table_scorer({"mission 0": [ambiguous]}, []), 0.3, OracleHelper(), expert=PlanExpert(robot)
    )
    assert ep.outcome == "helper_halted" and robot.executed == []
    assert ep.steps[0].decision == "halt" and ep.steps[0].reason == "helper_halted"


def test_empty_set_halts_and_wrong_singleton_fails():
    robot = LineRobot([0, 1])
    ep = run_episode(robot, table_scorer({"mission 0": [np.full(6, 1 / 6)]}, []), 0.5, OracleHelper())
    assert ep.outcome == "empty_set" and ep.steps[0].prediction_set == [] and robot.executed == []

    robot = LineRobot([0, 1])
    ep = run_episode(robot, table_scorer({"mission 0": [onehot(3)]}, []), 0.5, OracleHelper())
    assert ep.outcome == "mission_failed" and robot.executed == [3]


def test_step_cap():
    robot = LineRobot([2] * 10)
    ep = run_episode(
        robot, table_scorer({"mission 0": [onehot(2)] * 10}, []), 0.5, OracleHelper(), max_steps=4
    )
    assert ep.outcome == "step_cap" and len(ep.steps) == 4 and robot.executed == [2] * 4


def test_lockstep_batches_prompts_of_active_episodes():
    robots = [LineRobot([1] * h, seed=i) for i, h in enumerate([1, 3, 2])]
    calls = []
    tables = {f"mission {i}": [onehot(1)] * 3 for i in range(3)}
    eps = run_episodes(robots, table_scorer(tables, calls), 0.5, OracleHelper())
    assert [e.outcome for e in eps] == ["success"] * 3
    assert [len(c) for c in calls] == [3, 2, 1]  # finished episodes drop out of the batch
    assert [len(e.steps) for e in eps] == [1, 3, 2]


def test_summary_figures():
    ambiguous = np.array([0.4, 0.0, 0.4, 0.0, 0.0, 0.2])
    robots = [
        LineRobot([0, 0], seed=0, family="GoTo"),
        LineRobot([2], seed=1, family="PickUp"),
        LineRobot([4], seed=2, family="PutNext"),
    ]
    tables = {"mission 0": [ambiguous, onehot(0)], "mission 1": [onehot(2)], "mission 2": [np.full(6, 1 / 6)]}
    eps = run_episodes(
        robots, table_scorer(tables, []), 0.3, OracleHelper(), experts=[PlanExpert(r) for r in robots]
    )
    s = summarize(eps)
    # steps: {0,2} help, {0} auto, {2} auto, ∅ halt → 4 decisions
    assert s["n_episodes"] == 3 and s["n_steps"] == 4
    assert s["success_rate"] == pytest.approx(2 / 3) and s["autonomous_success_rate"] == pytest.approx(1 / 3)
    assert s["help_rate"] == pytest.approx(1 / 4) and s["set_size"] == pytest.approx(4 / 4)
    assert s["empty_step_rate"] == pytest.approx(1 / 4) and s["deviation_rate"] == 0.0
    assert s["outcomes"] == {"success": 2, "empty_set": 1}
    assert s["per_family"]["GoTo"]["help_rate"] == pytest.approx(1 / 2)
    d = eps[0].to_dict()
    assert d["success"] and d["n_help"] == 1 and d["steps"][0]["prediction_set"] == [0, 2]


def test_terminal_helper_reads_a_choice_members_first_and_outside_the_set():
    answers = iter(["7", "x", "2"])
    out = io.StringIO()
    helper = TerminalHelper(read=lambda prompt: next(answers), out=out)
    req = HelpRequest(
        t=2,
        mission="go to the red ball",
        candidates=(0, 2),
        probs=np.array([0.4, 0, 0.5, 0, 0, 0.1]),
        history=(1, 2),
    )
    assert helper.ask(req) == 2  # "7" and "x" are not actions: asked again
    text = out.getvalue()
    assert "Step 3: the planner is not sure. Mission: go to the red ball" in text
    assert "actions so far (2): turn right, go forward" in text
    lines = [ln for ln in text.splitlines() if "confidence" in ln]
    # members first (by confidence) and marked, then the other four, unmarked and labelled
    assert [ln.split(":")[0].strip() for ln in lines] == ["* 2", "* 0", "1", "3", "4", "5"]
    assert all("(outside the set)" in ln for ln in lines[2:]) and "confidence 0.50" in lines[0]
    assert text.count("please type one of 0/2") == 2
    assert TerminalHelper(read=lambda p: "none", out=io.StringIO()).ask(req) is None
    out = io.StringIO()
    assert TerminalHelper(read=lambda p: "5", out=out).ask(req) == 5  # outside the set: allowed, said so
    assert "5 (toggle) is outside the set" in out.getvalue()

    def eof(prompt):
        raise EOFError

    assert TerminalHelper(read=eof, out=io.StringIO()).ask(req) is None


def test_a_choice_outside_the_set_is_executed_and_abandonment_halts():
    from cofine.planner import HelpAbandoned

    ambiguous = np.array([0.4, 0.0, 0.4, 0.0, 0.0, 0.2])  # C = {0, 2} at δ = 0.3
    robot = LineRobot([5, 2])
    helper = TerminalHelper(read=lambda p: "5", out=io.StringIO())
    ep = run_episode(robot, table_scorer({"mission 0": [ambiguous, onehot(2)]}, []), 0.3, helper)
    assert ep.outcome == "success" and robot.executed == [5, 2]
    assert ep.steps[0].decision == "help" and ep.steps[0].action == 5 and 5 not in ep.steps[0].prediction_set

    class Gone:
        def ask(self, request):
            raise HelpAbandoned("the page was closed")

    robot = LineRobot([5, 2])
    ep = run_episode(robot, table_scorer({"mission 0": [ambiguous]}, []), 0.3, Gone())
    assert ep.outcome == "abandoned" and ep.steps[0].reason == "abandoned" and robot.executed == []


def test_terminal_helper_none_halts_the_robot():
    robot = LineRobot([0, 2])
    ambiguous = np.array([0.4, 0.0, 0.4, 0.0, 0.0, 0.2])
    helper = TerminalHelper(read=lambda p: "none", out=io.StringIO())
    ep = run_episode(robot, table_scorer({"mission 0": [ambiguous]}, []), 0.3, helper)
    assert isinstance(ep, Episode) and ep.outcome == "helper_halted" and robot.executed == []


def test_terminal_question_names_the_episode_and_none_offers_to_stop_the_run():
    scenarios = [("fake/Line-v0", 0), ("fake/Line-v0", 1), ("fake/Line-v0", 2)]
    req = HelpRequest(
        t=0, mission="go", candidates=(0, 2), probs=np.array([0.4, 0, 0.5, 0, 0, 0.1]), env_id="fake/Line-v0", seed=1
    )
    prompts: list[str] = []

    def reader(*answers):
        it = iter(answers)
        return lambda prompt: prompts.append(prompt) or next(it)

    out = io.StringIO()
    helper = TerminalHelper(read=reader("2"), out=out, scenarios=scenarios)
    assert helper.ask(req) == 2
    assert "Episode 2 of 3, step 1: the planner is not sure. Mission: go" in out.getvalue()
    assert "or 'none' to stop the robot in this episode]" in prompts[-1]
    # "none" stops this episode only, says so, and offers to stop the run; the default is to go on
    out = io.StringIO()
    helper = TerminalHelper(read=reader("none", ""), out=out, scenarios=scenarios)
    assert helper.ask(req) is None and not helper.stop_requested
    assert "'none' stops the robot in this episode only; episode 3 follows" in out.getvalue()
    assert prompts[-1] == "Stop the whole run as well (no episode after this one)? [y/N]: "
    out = io.StringIO()
    helper = TerminalHelper(read=reader("n", "y"), out=out, scenarios=scenarios)
    assert helper.ask(HelpRequest(0, "go", (0, 2), req.probs, env_id="fake/Line-v0", seed=0)) is None
    assert helper.stop_requested and "episodes 2-3 follow" in out.getvalue()
    # the last episode (or a helper that does not know the run): nothing to offer
    last = HelpRequest(0, "go", (0, 2), req.probs, env_id="fake/Line-v0", seed=2)
    out = io.StringIO()
    helper = TerminalHelper(read=reader("none"), out=out, scenarios=scenarios)
    assert helper.ask(last) is None and "Episode 3 of 3, step 1" in out.getvalue()
    assert "Stop the whole run" not in prompts[-1] and not helper.stop_requested
    out = io.StringIO()
    assert TerminalHelper(read=reader("none"), out=out).ask(req) is None
    assert "Step 1: the planner is not sure" in out.getvalue() and "or 'none' to stop the robot]" in prompts[-1]
