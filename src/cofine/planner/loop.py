"""The conformal help-asking planner in closed loop (paper §2 "Conformal NL-based Planners", eq. 1).

Each step t of a :class:`~cofine.planner.task.Task`: read its prompt ℓ(t) and its K options; score the
prompt over them (g(· | ℓ(t))); form C(t) = {i : g(i|ℓ(t)) ≥ δ}; if |C(t)| = 1 carry out its option, if
|C(t)| > 1 ask the helper to pick one, shown that step's labelled options (one of the set's; a person may
pick any; none: halt), if C(t) = ∅ halt. Several episodes run in lockstep so their prompts are scored in
one batch. A BabyAI :class:`~cofine.planner.robot.Robot` runs through the same loop as a
:class:`~cofine.planner.robot.RobotTask` (:func:`run_episodes`).
"""

from __future__ import annotations

import math
from collections import Counter
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from typing import Any, Protocol

import numpy as np

from cofine.actions import ACTIONS
from cofine.conformal import prediction_sets
from cofine.errors import CofineError
from cofine.labels import check_num_options, labels_for
from cofine.planner.helpers import BotExpert, HelpAbandoned, Helper, HelpRequest
from cofine.planner.robot import Robot, RobotTask
from cofine.planner.task import Task

ScoreFn = Callable[[Sequence[str]], np.ndarray]  # N prompts -> (N, 6) g(· | ℓ) over the six actions
# N prompts and their K's -> (N, max K) g(· | ℓ), NaN after each row's K (Scorer.score_prompts)
OptionScoreFn = Callable[..., np.ndarray]
StepHook = Callable[[int, "StepRecord"], None]  # (episode index, the step just decided)

HALT_REASONS = ("empty_set", "helper_halted", "abandoned", "mission_failed", "env_step_limit", "step_cap")


class PromptScorer(Protocol):
    """What the loop needs of a scorer (``cofine.scoring.Scorer``): each prompt over its own K options."""

    def score_prompts(self, prompts: Sequence[str], *, num_options: Sequence[int]) -> np.ndarray: ...


class HasDelta(Protocol):
    """What the loop needs of a calibration: δ (``cofine.conformal.Calibration``, ``ConformalPredictor``)."""

    @property
    def delta(self) -> float: ...


@dataclass
class StepRecord:
    """One decision: the step's options, the set C(t), how the option was chosen, and the expert's option.

    ``probs``, ``prediction_set``, ``action`` and ``expert_action`` index ``options`` (labelled
    ``cofine.labels.labels_for(len(options))``); ``options`` default to the six BabyAI actions.
    """

    t: int
    probs: list[float]  # g(· | ℓ(t)), K values
    prediction_set: list[int]  # C(t)
    decision: str  # "auto" (singleton), "help" (helper chose, possibly outside C(t)), "halt"
    action: int | None  # the option carried out (None when halting)
    expert_action: int | None = None
    reason: str | None = None  # halt reason (HALT_REASONS) when decision == "halt"
    options: tuple[str, ...] = ACTIONS

    @property
    def labels(self) -> tuple[str, ...]:
        return labels_for(len(self.options))

    def caption(self) -> list[str]:
        """Short lines for a rendered frame: the set and the decision."""
        lab, opt = self.labels, self.options
        s = ", ".join(f"{lab[a]} {opt[a]} ({self.probs[a]:.2f})" for a in self.prediction_set) or "empty"
        if self.decision == "halt":
            what = f"halt: {self.reason}"
        else:
            what = f"{'helper chose' if self.decision == 'help' else 'execute'}: {opt[self.action]}"
        return [f"step {self.t + 1}  C(t) = {{{s}}}", what]

    def describe(self) -> str:
        lab, opt = self.labels, self.options
        s = ", ".join(f"{lab[a]}:{opt[a]} {self.probs[a]:.2f}" for a in self.prediction_set) or "empty"
        if self.decision == "halt":
            what = f"HALT ({self.reason})"
        else:
            what = f"{'asked helper' if self.decision == 'help' else 'auto'} -> {opt[self.action]}"
        return f"t={self.t:<3d} C(t)={{{s}}}  {what}"

    def to_dict(self) -> dict:
        """JSON form; ``options`` is left out when they are the six BabyAI actions (the formats' default)."""
        d = asdict(self)
        if self.options == ACTIONS:
            del d["options"]
        else:
            d["options"] = list(self.options)
        return d


@dataclass
class Episode:
    """A closed-loop run of one task. ``outcome``: "success" or a halt reason (HALT_REASONS)."""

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
    def n_steps(self) -> int:
        """Decisions taken (a halt counts as one)."""
        return len(self.steps)

    @property
    def n_help(self) -> int:
        """Steps where the helper chose the option."""
        return sum(s.decision == "help" for s in self.steps)

    @property
    def n_help_requests(self) -> int:
        """Steps whose set was not a singleton (the helper was asked, whether or not it answered)."""
        return sum(len(s.prediction_set) > 1 for s in self.steps)

    def to_dict(self) -> dict:
        d = {k: v for k, v in asdict(self).items() if k not in ("frames", "steps")}
        d.update(success=self.success, n_steps=len(self.steps), n_help=self.n_help)
        d["steps"] = [s.to_dict() for s in self.steps]
        return d


def delta_of(predictor: HasDelta | float) -> float:
    """δ of a calibration or predictor (anything with ``.delta``), or a number; CofineError unless a number ≥ 0."""
    d = getattr(predictor, "delta", predictor)
    if isinstance(d, bool) or not isinstance(d, int | float | np.floating | np.integer):
        raise CofineError(
            f"the planner needs a δ: a calibration or predictor with a .delta, or a number; got {predictor!r}"
        )
    d = float(d)
    if not (math.isfinite(d) and 0.0 <= d):
        raise CofineError(f"δ = {d!r} is not a number ≥ 0; calibrate again (cofine calibrate)")
    return d


def score_fn_of(scorer: PromptScorer | OptionScoreFn) -> OptionScoreFn:
    """``fn(prompts, num_options=[K, ...]) -> (N, max K)`` from a Scorer or from such a callable."""
    method = getattr(scorer, "score_prompts", None)
    if method is not None:
        return method
    if not callable(scorer):
        raise CofineError(
            f"the planner needs a scorer (cofine.scoring.Scorer) or a function (prompts, num_options); got {scorer!r}"
        )
    return scorer


class _Run:
    """Mutable state of one lockstep episode."""

    def __init__(self, task: Task, reset: bool):
        self.task = task
        if reset:
            task.reset()
        self.chosen: list[int] = []  # the option carried out at each step so far
        self.chosen_text: list[str] = []
        self.ep = Episode(
            env_id=getattr(task, "env_id", None),
            seed=getattr(task, "seed", None),
            mission=str(getattr(task, "mission", "") or ""),
            family=getattr(task, "family", None),
        )
        self.prompt, self.options, self.mission = "", (), self.ep.mission

    def read_step(self, t: int) -> None:
        """This step's prompt, options and mission line, checked."""
        prompt, options = self.task.prompt, tuple(self.task.options)
        self.mission = str(getattr(self.task, "mission", "") or "")
        where = f"task {self.ep.env_id or type(self.task).__name__} step {t}"
        if not isinstance(prompt, str) or not prompt:
            raise CofineError(f"{where}: the prompt must be a non-empty string")
        if not all(isinstance(o, str) for o in options):
            raise CofineError(f"{where}: the options must be strings, got {options!r}")
        check_num_options(len(options), where)
        self.prompt, self.options = prompt, options

    def frame(self, caption: list[str]) -> None:
        get = getattr(self.task, "frame", None)
        img = get() if get is not None else None
        if img is not None:
            self.ep.frames.append((img, caption))


def _decide(run: _Run, probs: np.ndarray, delta: float, helper: Helper, t: int) -> StepRecord:
    """C(t) and the decision for one episode; probs (K,) over this step's options."""
    k = len(run.options)
    cset = [int(a) for a in np.flatnonzero(prediction_sets(probs[None, :], delta)[0])]
    expert = run.task.expert()
    expert = None if expert is None else int(expert)
    rec = StepRecord(
        t=t,
        probs=[float(p) for p in probs],
        prediction_set=cset,
        decision="auto",
        action=None,
        options=run.options,
    )
    rec.expert_action = expert
    if not cset:
        rec.decision, rec.reason = "halt", "empty_set"
    elif len(cset) == 1:
        rec.action = cset[0]
    else:
        scene = getattr(run.task, "scene", None)
        request = HelpRequest(
            t,
            run.mission,
            tuple(cset),
            probs,
            expert,
            history=tuple(run.chosen),
            scene=scene() if scene is not None else None,
            env_id=run.ep.env_id,
            seed=run.ep.seed,
            options=run.options,
            prompt=run.prompt,
            history_options=tuple(run.chosen_text),
        )
        try:
            answer = helper.ask(request)
        except HelpAbandoned:
            rec.decision, rec.reason = "halt", "abandoned"
            return rec
        if answer is None or not 0 <= int(answer) < k:
            rec.decision, rec.reason = "halt", "helper_halted"
        else:  # a person may choose outside C(t); the interventions log records it
            rec.decision, rec.action = "help", int(answer)
    return rec


def _scores(fn: OptionScoreFn, prompts: list[str], ks: list[int]) -> np.ndarray:
    """(B, max K) float64 scores of the prompts, checked against their K's."""
    table = np.asarray(fn(prompts, num_options=ks), dtype=np.float64)  # (B, max K)
    if table.ndim != 2 or table.shape[0] != len(prompts) or table.shape[1] < max(ks):
        raise CofineError(
            f"the scorer returned a table of shape {table.shape} for {len(prompts)} prompts of up to "
            f"{max(ks)} options; it must be (N, max K)"
        )
    return table


def run_tasks(
    tasks: Sequence[Task],
    scorer: PromptScorer | OptionScoreFn,
    predictor: HasDelta | float,
    helper: Helper,
    *,
    max_steps: int = 64,
    on_step: StepHook | None = None,
    reset: bool = True,
) -> list[Episode]:
    """Run the planner on each task until it is done, a halt or ``max_steps`` decisions; lockstep batches.

    Args:
        tasks: :class:`~cofine.planner.task.Task` objects, each ``reset()`` first (unless ``reset=False``).
        scorer: a ``cofine.scoring.Scorer``, or a function ``(prompts, num_options=[K, ...])`` returning
            the (N, max K) table g(· | ℓ), NaN after each row's K.
        predictor: δ: a ``cofine.conformal.Calibration``, a ``ConformalPredictor`` (anything with
            ``.delta``) or a number.
        helper: who answers when |C(t)| > 1 (``OracleHelper``, ``TerminalHelper``, the web helper).
        max_steps: decisions per episode before it stops as "step_cap".
        on_step: called with (task index, StepRecord) after each decision.

    Returns one :class:`Episode` per task, in order: its steps (options, probs, C(t), decision, the
    expert's option), outcome, ``success``, ``n_help``, ``n_help_requests``.
    """
    fn, delta = score_fn_of(scorer), delta_of(predictor)
    runs = [_Run(task, reset) for task in tasks]
    for t in range(max_steps):
        active = [i for i, r in enumerate(runs) if r.ep.outcome == "running"]
        if not active:
            break
        for i in active:
            runs[i].read_step(t)
        ks = [len(runs[i].options) for i in active]
        table = _scores(fn, [runs[i].prompt for i in active], ks)
        for i, row, k in zip(active, table, ks, strict=True):
            run = runs[i]
            rec = _decide(run, row[:k], delta, helper, t)
            run.ep.steps.append(rec)
            run.frame([run.mission, *rec.caption()])
            if on_step is not None:
                on_step(i, rec)
            if rec.decision == "halt":
                run.ep.outcome = rec.reason or "helper_halted"
                continue
            run.task.step(rec.action)
            run.chosen.append(rec.action)
            run.chosen_text.append(run.options[rec.action])
            if run.task.done:
                run.ep.outcome = (
                    "success"
                    if run.task.success
                    else ("env_step_limit" if getattr(run.task, "truncated", False) else "mission_failed")
                )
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


def run_task(
    task: Task, scorer: PromptScorer | OptionScoreFn, predictor: HasDelta | float, helper: Helper, **kw: Any
) -> Episode:
    """One closed-loop episode of ``task`` (see :func:`run_tasks`)."""
    return run_tasks([task], scorer, predictor, helper, **kw)[0]


def six_action_scorer(score_fn: ScoreFn) -> OptionScoreFn:
    """A loop scorer from a function of the prompts alone that scores the six BabyAI actions."""

    def score(prompts: Sequence[str], num_options: Sequence[int]) -> np.ndarray:
        if any(k != len(ACTIONS) for k in num_options):
            raise CofineError(
                "this score function scores the six BabyAI actions only; pass a cofine.scoring.Scorer "
                "(or a function of (prompts, num_options)) for steps of other K"
            )
        return score_fn(prompts)

    return score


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
    """The planner on BabyAI robots (:class:`RobotTask`: Appendix A's prompts in ``style``, the six
    actions), through :func:`run_tasks`; ``score_fn(prompts) -> (N, 6)``, ``experts`` BotExperts or None."""
    experts = list(experts) if experts is not None else [None] * len(robots)
    tasks = [RobotTask(r, style, e) for r, e in zip(robots, experts, strict=True)]
    return run_tasks(tasks, six_action_scorer(score_fn), delta, helper, max_steps=max_steps, on_step=on_step)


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
