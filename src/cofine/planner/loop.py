"""The conformal help-asking planner in closed loop (paper §2 "Conformal NL-based Planners", eq. 1).

Each step t: build ℓ(t) from the mission, the current percepts and the actions taken so far; score it
(g(· | ℓ(t))); form C(t) = {a : g(a|ℓ(t)) ≥ δ}; if |C(t)| = 1 execute its action, if |C(t)| > 1 ask the
helper to pick an action (one of the set's; a person may pick any; none: halt), if C(t) = ∅ halt.
Several episodes run in lockstep so their prompts are scored in one batch.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field

import numpy as np

from cofine.actions import ACTIONS, NUM_ACTIONS
from cofine.conformal import prediction_sets
from cofine.planner.helpers import BotExpert, HelpAbandoned, Helper, HelpRequest
from cofine.planner.robot import Robot

ScoreFn = Callable[[Sequence[str]], np.ndarray]  # N prompts -> (N, 6) g(· | ℓ)
StepHook = Callable[[int, "StepRecord"], None]  # (episode index, the step just decided)

HALT_REASONS = ("empty_set", "helper_halted", "abandoned", "mission_failed", "env_step_limit", "step_cap")


@dataclass
class StepRecord:
    """One decision: the set C(t), how the action was chosen, and what the expert would have done."""

    t: int
    probs: list[float]  # g(· | ℓ(t)), 6 values
    prediction_set: list[int]  # C(t)
    decision: str  # "auto" (singleton), "help" (helper chose, possibly outside C(t)), "halt"
    action: int | None  # executed action (None when halting)
    expert_action: int | None = None
    reason: str | None = None  # halt reason (HALT_REASONS) when decision == "halt"

    def caption(self) -> list[str]:
        """Short lines for a rendered frame: the set and the decision."""
        s = ", ".join(f"{a} {ACTIONS[a]} ({self.probs[a]:.2f})" for a in self.prediction_set) or "empty"
        if self.decision == "halt":
            what = f"halt: {self.reason}"
        else:
            what = f"{'helper chose' if self.decision == 'help' else 'execute'}: {ACTIONS[self.action]}"
        return [f"step {self.t + 1}  C(t) = {{{s}}}", what]

    def describe(self) -> str:
        s = ", ".join(f"{a}:{ACTIONS[a]} {self.probs[a]:.2f}" for a in self.prediction_set) or "empty"
        if self.decision == "halt":
            what = f"HALT ({self.reason})"
        else:
            what = f"{'asked helper' if self.decision == 'help' else 'auto'} -> {ACTIONS[self.action]}"
        return f"t={self.t:<3d} C(t)={{{s}}}  {what}"


@dataclass
class Episode:
    """A closed-loop run on one scenario. ``outcome``: "success" or a halt reason."""

    env_id: str | None
    seed: int | None
    mission: str
    family: str | None
    steps: list[StepRecord] = field(default_factory=list)
    outcome: str = "running"
    frames: list = field(default_factory=list, repr=False)  # (frame, caption lines), when rendering

    @property
    def success(self) -> bool:
        return self.outcome == "success"

    @property
    def n_help(self) -> int:
        return sum(s.decision == "help" for s in self.steps)

    def to_dict(self) -> dict:
        d = {k: v for k, v in asdict(self).items() if k not in ("frames", "steps")}
        d.update(success=self.success, n_steps=len(self.steps), n_help=self.n_help)
        d["steps"] = [asdict(s) for s in self.steps]
        return d


class _Run:
    """Mutable state of one lockstep episode."""

    def __init__(self, robot: Robot, expert: BotExpert | None):
        self.robot, self.expert = robot, expert
        self.obs = robot.observe()
        self.actions: list[int] = []
        self.ep = Episode(
            env_id=getattr(robot, "env_id", None),
            seed=getattr(robot, "seed", None),
            mission=self.obs.mission,
            family=getattr(robot, "family", None),
        )

    def frame(self, caption: list[str]) -> None:
        get = getattr(self.robot, "frame", None)
        img = get() if get is not None else None
        if img is not None:
            self.ep.frames.append((img, caption))


def _decide(run: _Run, probs: np.ndarray, delta: float, helper: Helper, t: int) -> StepRecord:
    """C(t) and the decision for one episode; probs (6,)."""
    cset = [int(a) for a in np.flatnonzero(prediction_sets(probs[None, :], delta)[0])]
    expert = run.expert.suggest(run.actions[-1] if run.actions else None) if run.expert else None
    rec = StepRecord(t=t, probs=[float(p) for p in probs], prediction_set=cset, decision="auto", action=None)
    rec.expert_action = expert
    if not cset:
        rec.decision, rec.reason = "halt", "empty_set"
    elif len(cset) == 1:
        rec.action = cset[0]
    else:
        scene = getattr(run.robot, "scene", None)
        request = HelpRequest(
            t,
            run.obs.mission,
            tuple(cset),
            probs,
            expert,
            history=tuple(run.actions),
            scene=scene() if scene is not None else None,
            env_id=run.ep.env_id,
            seed=run.ep.seed,
        )
        try:
            answer = helper.ask(request)
        except HelpAbandoned:
            rec.decision, rec.reason = "halt", "abandoned"
            return rec
        if answer is None or not 0 <= int(answer) < NUM_ACTIONS:
            rec.decision, rec.reason = "halt", "helper_halted"
        else:  # a person may choose outside C(t); the interventions log records it
            rec.decision, rec.action = "help", int(answer)
    return rec


def run_episodes(
    robots: Sequence[Robot],
    score_fn: ScoreFn,
    delta: float,
    helper: Helper,
    style: str = "paper",
    max_steps: int = 64,
    experts: Sequence[BotExpert | None] | None = None,
    on_step: StepHook | None = None,
) -> list[Episode]:
    """Run the planner on each robot until success, a halt or ``max_steps`` decisions; lockstep batches."""
    from cofine.prompts import build_prompt

    experts = list(experts) if experts is not None else [None] * len(robots)
    runs = [_Run(r, e) for r, e in zip(robots, experts, strict=True)]
    for t in range(max_steps):
        active = [i for i, r in enumerate(runs) if r.ep.outcome == "running"]
        if not active:
            break
        prompts = [
            build_prompt(runs[i].obs.mission, runs[i].obs.as_step(), runs[i].actions, t, style)
            for i in active
        ]
        probs = np.asarray(score_fn(prompts), dtype=np.float64)  # (B, 6)
        for i, p in zip(active, probs, strict=True):
            run = runs[i]
            rec = _decide(run, p, delta, helper, t)
            run.ep.steps.append(rec)
            run.frame([run.obs.mission, *rec.caption()])
            if on_step is not None:
                on_step(i, rec)
            if rec.decision == "halt":
                run.ep.outcome = rec.reason or "helper_halted"
                continue
            result = run.robot.execute(rec.action)
            run.actions.append(rec.action)
            if result.done:
                run.ep.outcome = (
                    "success"
                    if result.success
                    else ("env_step_limit" if result.truncated else "mission_failed")
                )
            else:
                run.obs = run.robot.observe()
    for run in runs:
        if run.ep.outcome == "running":
            run.ep.outcome = "step_cap"
        run.frame(
            [
                run.ep.mission,
                f"outcome: {run.ep.outcome} after {len(run.ep.steps)} steps, {run.ep.n_help} helped",
            ]
        )
    return [r.ep for r in runs]


def run_episode(robot: Robot, score_fn: ScoreFn, delta: float, helper: Helper, **kw) -> Episode:
    """One closed-loop episode (see :func:`run_episodes`); ``expert=`` an optional BotExpert."""
    expert = kw.pop("expert", None)
    return run_episodes([robot], score_fn, delta, helper, experts=[expert], **kw)[0]


def summarize(episodes: Sequence[Episode]) -> dict:
    """Closed-loop figures: success rate, help rate (helped steps / decisions), set sizes, halt reasons.

    ``autonomous_success_rate`` = succeeded without any help; ``deviation_rate`` = executed singletons
    that differ from the expert's action (only where an expert ran alongside).
    """
    steps = [s for e in episodes for s in e.steps]
    n_ep, n_st = len(episodes), len(steps)
    sizes = np.array([len(s.prediction_set) for s in steps], dtype=float)
    with_expert = [s for s in steps if s.expert_action is not None and s.decision == "auto"]
    out = {
        "n_episodes": n_ep,
        "n_steps": n_st,
        "success_rate": float(np.mean([e.success for e in episodes])) if n_ep else 0.0,
        "autonomous_success_rate": float(np.mean([e.success and e.n_help == 0 for e in episodes]))
        if n_ep
        else 0.0,
        "help_rate": float(np.mean(sizes > 1)) if n_st else 0.0,
        "set_size": float(sizes.mean()) if n_st else 0.0,
        "empty_step_rate": float(np.mean(sizes == 0)) if n_st else 0.0,
        "mean_steps": n_st / n_ep if n_ep else 0.0,
        "deviation_rate": float(np.mean([s.action != s.expert_action for s in with_expert]))
        if with_expert
        else None,
        "outcomes": dict(Counter(e.outcome for e in episodes)),
    }
    fams = sorted({e.family for e in episodes if e.family})
    if len(fams) > 1:
        out["per_family"] = {f: summarize([e for e in episodes if e.family == f]) for f in fams}
    return out
