"""The task interface of the help-asking planner: what the closed loop needs of a problem, BabyAI or yours.

A task is a run of multiple-choice decisions. At each step it offers a ``prompt`` ℓ(t), the whole text
the LLM reads (its options listed in it, ending where the answer label follows, as in
:mod:`cofine.episodes`; :func:`cofine.prompts.mcq_prompt` writes a default layout), and its ``options``:
K option texts, 2 ≤ K ≤ 26, labelled ``cofine.labels.labels_for(K)`` in order ("0".."9" up to ten
options, else "A".."Z"). K may change from step to step. ``step(i)`` carries out option i; the loop
then reads ``done`` and ``success``. ``expert()`` is the right option at this step where one is known
(an oracle helper answers with it, logs compare a person's answer to it), else None; the loop calls it
once per step, before ``step``.

The loop (:func:`cofine.planner.run_task`) calls ``reset()`` first, then per step reads ``prompt`` and
``options``, scores the prompt over its K options, forms C(t) = {i : g(i | ℓ(t)) ≥ δ} and acts on a
singleton or asks the helper. Besides the members of :class:`Task`, it uses these when a task has them:
``mission`` (a line for the helper and the rendered frames; default ""), ``truncated`` (the episode
ended by a step limit: outcome "env_step_limit" instead of "mission_failed"), ``scene()`` (what a person
sees, :class:`cofine.planner.Scene`), ``frame()`` (an RGB image for GIFs), and ``env_id``, ``seed``,
``family`` (they name the episode in results, logs and per-family summaries).

:class:`cofine.planner.SimRobot` is the BabyAI/minicity implementation (the six actions, Appendix A's
prompts, BabyAIBot as the expert); :class:`cofine.planner.RobotTask` makes one of any
:class:`cofine.planner.Robot`.

Example (a task of two steps with 2 and then 3 options, a fake scorer, the oracle answering):
    >>> import numpy as np
    >>> from cofine.planner import OracleHelper, run_task
    >>> from cofine.prompts import mcq_prompt
    >>> class Kitchen:
    ...     steps = (("Which tool cuts bread?", ("knife", "spoon"), 0),
    ...              ("Where do knives go?", ("top drawer", "oven", "sink"), 0))
    ...     def reset(self): self.t, self.done, self.success = 0, False, False
    ...     @property
    ...     def prompt(self): return mcq_prompt(self.steps[self.t][0], self.options)
    ...     @property
    ...     def options(self): return self.steps[self.t][1]
    ...     def expert(self): return self.steps[self.t][2]
    ...     def step(self, index):
    ...         self.done = index != self.expert() or self.t == len(self.steps) - 1
    ...         self.success, self.t = index == self.expert() and self.done, self.t + 1
    >>> def score(prompts, num_options):  # stands in for cofine.scoring.Scorer: (N, max K), NaN-padded
    ...     rows = {2: [0.8, 0.2], 3: [0.45, 0.45, 0.1]}
    ...     return np.array([rows[k] + [np.nan] * (max(num_options) - k) for k in num_options])
    >>> ep = run_task(Kitchen(), score, 0.3, OracleHelper())  # 0.3: a δ, or any object with .delta
    >>> ep.outcome, ep.n_help, [s.prediction_set for s in ep.steps]
    ('success', 1, [[0], [0, 1]])
    >>> ep.steps[1].options
    ('top drawer', 'oven', 'sink')
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Protocol, runtime_checkable


@runtime_checkable
class Task(Protocol):
    """What the planner loop drives: one episode of decisions, each over its own options (see the module)."""

    def reset(self) -> None:
        """Start an episode; afterwards ``prompt`` and ``options`` are those of step 0."""
        ...

    @property
    def prompt(self) -> str:
        """ℓ(t): the text the LLM reads at this step, ending where the answer label follows."""
        ...

    @property
    def options(self) -> Sequence[str]:
        """This step's K option texts (2 ≤ K ≤ 26), labelled ``cofine.labels.labels_for(K)``."""
        ...

    def step(self, index: int) -> object:
        """Carry out option ``index`` (0..K-1) of this step; the return value is not used."""
        ...

    @property
    def done(self) -> bool:
        """The episode is over (accomplished, failed or cut off)."""
        ...

    @property
    def success(self) -> bool:
        """The episode is over and its goal was reached."""
        ...

    def expert(self) -> int | None:
        """The right option of this step where an expert knows it, else None (called once per step)."""
        ...
