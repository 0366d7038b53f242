"""Who answers when |C(t)| > 1 (paper §2): a person (terminal or web page), or an oracle with the expert's action.

The expert is minigrid's ``BabyAIBot`` run alongside the robot in advising mode: it is told the action
actually taken each step, so it replans from wherever the planner has led the robot.
"""

from __future__ import annotations

import sys
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any, Protocol, TextIO

import numpy as np

from cofine.actions import ACTIONS, NUM_ACTIONS
from cofine.labels import labels_for
from cofine.planner.scene import Scene


@dataclass(frozen=True)
class HelpRequest:
    """The question put to a helper at step ``t``: choose this step's option; C(t) = ``candidates``.

    ``options`` are the step's K option texts (default: the six BabyAI actions), labelled ``labels``;
    ``candidates``, ``expert_action`` and ``history`` index options, ``probs`` (K,) is g(· | ℓ(t)).
    ``history`` holds the options carried out so far and ``history_options`` their texts (empty: read
    them off ``options``, as for BabyAI, whose options never change); ``prompt`` is the text the LLM read;
    ``scene`` what a person sees (None for a task without one); ``env_id`` and ``seed`` name the
    scenario. Only the oracle may look at ``expert_action``.
    """

    t: int
    mission: str
    candidates: tuple[int, ...]
    probs: np.ndarray  # (K,) g(· | ℓ(t))
    expert_action: int | None = None  # only the oracle may look at this
    history: tuple[int, ...] = ()
    scene: Scene | None = None
    env_id: str | None = None
    seed: int | None = None
    options: tuple[str, ...] = ACTIONS
    prompt: str = ""
    history_options: tuple[str, ...] = ()

    @property
    def k(self) -> int:
        return len(self.options)

    @property
    def labels(self) -> tuple[str, ...]:
        """The label of each option ("0".."9" for K ≤ 10, else "A".."Z"), as the prompt shows them."""
        return labels_for(self.k)

    @property
    def history_names(self) -> tuple[str, ...]:
        """The texts of the options carried out so far."""
        if self.history_options or not self.history:
            return tuple(self.history_options)
        return tuple(self.options[a] for a in self.history)

    def choice_of(self, answer: str) -> int | None:
        """The option index a typed ``answer`` names (its label; digits also as a number), else None."""
        labels = self.labels
        if labels[0].isdigit():
            return int(answer) if answer.isdecimal() and int(answer) < self.k else None
        if answer in labels:
            return labels.index(answer)
        up = answer.upper()
        return labels.index(up) if up in labels else None


class HelpAbandoned(Exception):  # noqa: N818 - an outcome, not a failure
    """Raised by a helper whose question can no longer be answered: the episode is abandoned.

    ``reason`` says why, as the interventions log records it: "timeout" (nobody watched the open
    question for the helper's time limit) or "stopped" (the run was stopped while it was open).
    """

    def __init__(self, message: str = "", reason: str | None = None):
        super().__init__(message)
        self.reason = reason


class Helper(Protocol):
    def ask(self, request: HelpRequest) -> int | None:
        """The option to carry out (0..K-1, usually one of ``request.candidates``), or None: halt the robot.

        May raise :class:`HelpAbandoned` when nobody is there to answer any more.
        """
        ...


class OracleHelper:
    """Answers with the expert's action τ(t); None (halt) if the expert's action is not in C(t)."""

    def ask(self, request: HelpRequest) -> int | None:
        a = request.expert_action
        return a if a is not None and a in request.candidates else None


HALT_WORDS = ("none", "n", "stop", "q", "quit")


def describe_request(request: HelpRequest, episode: tuple[int, int] | None = None) -> str:
    """The text a person reads before answering: the scene (or, without one and without a mission, the
    prompt), then the step's options under their labels, C(t)'s members first and marked ``*``.
    ``episode`` = (k, n) heads it "Episode k of n, step t"."""
    mission = f" Mission: {request.mission}" if request.mission else ""
    where = f"Episode {episode[0]} of {episode[1]}, step" if episode else "Step"
    lines = [f"\n{where} {request.t + 1}: the planner is not sure.{mission}"]
    if request.scene is not None:
        lines.append(request.scene.text())
    elif request.prompt and not request.mission:
        lines.extend("  | " + line for line in request.prompt.splitlines())
    done = ", ".join(request.history_names) or "none yet"
    lines.append(f"  actions so far ({len(request.history)}): {done}")
    lines.append("  the planner's prediction set C(t) (* = in the set):")
    labels, options, probs = request.labels, request.options, request.probs
    width = max(15, *(len(o) + 1 for o in options))
    others = [a for a in range(request.k) if a not in request.candidates]
    for a in sorted(request.candidates, key=lambda a: -probs[a]):
        lines.append(f"  * {labels[a]}: {options[a]:<{width}} confidence {probs[a]:.2f}")
    for a in others:
        lines.append(f"    {labels[a]}: {options[a]:<{width}} confidence {probs[a]:.2f}  (outside the set)")
    return "\n".join(lines)


class TerminalHelper:
    """Asks a person at the terminal: shows the scene and the step's options with C(t), reads an option's
    label (BabyAI: an action 0..5) or "none" to halt.

    Members of C(t) are listed first and marked; an option outside the set may be chosen too. Letter
    labels may be typed in either case, except that a lone "n" or "q" means "none" ("N", "Q" choose).

    ``scenarios``, the run's (env_id, seed) pairs in order, let a question say "episode k of n" and let
    "none", which stops the robot in this episode only, offer to stop the run as well: a "y" sets
    :attr:`stop_requested` (the caller ends the run after this episode; ``cofine plan`` does).
    """

    def __init__(
        self,
        read: Callable[[str], str] | None = None,
        out: TextIO | None = None,
        scenarios: Sequence[tuple[str | None, int | None]] | None = None,
    ):
        self.read = read  # None: the builtin input(), looked up when asking
        self.out = out
        self.scenarios = list(scenarios) if scenarios is not None else None
        self.stop_requested = False

    def episode_of(self, request: HelpRequest) -> tuple[int, int] | None:
        """(k, n): the request's episode among the run's scenarios, 1-based; None when unknown."""
        if not self.scenarios or (request.env_id, request.seed) not in self.scenarios:
            return None
        return self.scenarios.index((request.env_id, request.seed)) + 1, len(self.scenarios)

    def ask(self, request: HelpRequest) -> int | None:
        out = self.out or sys.stdout
        episode = self.episode_of(request)
        print(describe_request(request, episode), file=out, flush=True)
        labels = request.labels
        members = "/".join(labels[a] for a in request.candidates)
        span = f"{labels[0]}-{labels[-1]}"
        halt = "to stop the robot" + (" in this episode" if episode and episode[1] > 1 else "")
        while True:
            try:
                raw = self._read(f"Which action is right? [{members} in the set, any of {span}, or 'none' {halt}]: ")
            except EOFError:
                return None
            choice = labels.index(raw) if raw in labels else None  # "N" is a label, "n" means none
            if choice is None and raw.lower() in HALT_WORDS:
                self._offer_stop(episode, out)
                return None
            if choice is None:
                choice = request.choice_of(raw.lower() if labels[0].isdigit() else raw)
            if choice is not None:
                if choice not in request.candidates:
                    print(f"  {raw} ({request.options[choice]}) is outside the set; executing it", file=out)
                return choice
            print(f"  please type one of {members} (or another action {span}) or 'none'", file=out)

    def _read(self, prompt: str) -> str:
        return (self.read or input)(prompt).strip()

    def _offer_stop(self, episode: tuple[int, int] | None, out: TextIO) -> None:
        """After "none": say that it ends this episode only, and offer to stop the whole run."""
        if episode is None or episode[0] >= episode[1]:
            return  # the last (or only) episode: stopping it ends the run anyway
        k, n = episode
        rest = f"episode {n} follows" if k + 1 == n else f"episodes {k + 1}-{n} follow"
        print(f"  'none' stops the robot in this episode only; {rest}", file=out)
        try:
            raw = self._read("Stop the whole run as well (no episode after this one)? [y/N]: ")
        except EOFError:
            raw = ""
        if raw.lower() in ("y", "yes"):
            self.stop_requested = True
            print("  stopping the run after this episode", file=out, flush=True)


class BotExpert:
    """The expert action τ(t) at the robot's current state, from ``BabyAIBot`` in advising mode.

    Call :meth:`suggest` exactly once per step, *before* the action is executed, passing the action
    executed at the previous step. Returns None once the bot fails or gives up.
    """

    def __init__(self, env: Any):
        from cofine.envs.expert import FullyObservedBot

        self.bot: Any = None
        self.failed: str | None = None
        self._last: int | None = None
        try:
            self.bot = FullyObservedBot(env)
        except Exception as e:  # noqa: BLE001 - a bot failure is an outcome, reported as failed
            self.failed = type(e).__name__

    def suggest(self, executed: int | None) -> int | None:
        if self.bot is None:
            return None
        # None tells the bot its own suggestion was taken (its documented convention)
        taken = None if executed is None or executed == self._last else int(executed)
        try:
            action = int(self.bot.replan(taken))
        except Exception as e:  # noqa: BLE001
            self.bot, self.failed = None, type(e).__name__
            return None
        if not 0 <= action < NUM_ACTIONS:  # "done" or another non-primitive answer
            self.bot, self.failed = None, "bot_gave_up"
            return None
        self._last = action
        return action
