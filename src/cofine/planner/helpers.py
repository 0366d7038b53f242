"""Who answers when |C(t)| > 1 (paper §2): a person (terminal or web page), or an oracle with the expert's action.

The expert is minigrid's ``BabyAIBot`` run alongside the robot in advising mode: it is told the action
actually taken each step, so it replans from wherever the planner has led the robot.
"""

from __future__ import annotations

import sys
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Protocol, TextIO

import numpy as np

from cofine.actions import ACTIONS, NUM_ACTIONS
from cofine.planner.scene import Scene


@dataclass(frozen=True)
class HelpRequest:
    """The question put to a helper at step ``t``: choose the action to execute; C(t) = ``candidates``.

    ``history`` holds the actions executed so far; ``scene`` what a person sees (None for a robot
    without one); ``env_id`` and ``seed`` name the scenario. Only the oracle may look at ``expert_action``.
    """

    t: int
    mission: str
    candidates: tuple[int, ...]
    probs: np.ndarray  # (6,) g(· | ℓ(t))
    expert_action: int | None = None  # only the oracle may look at this
    history: tuple[int, ...] = ()
    scene: Scene | None = None
    env_id: str | None = None
    seed: int | None = None


class HelpAbandoned(Exception):  # noqa: N818 - an outcome, not a failure
    """Raised by a helper whose person went away (e.g. the browser was closed): the episode is abandoned."""


class Helper(Protocol):
    def ask(self, request: HelpRequest) -> int | None:
        """The action to execute (0..5, usually one of ``request.candidates``), or None: halt the robot.

        May raise :class:`HelpAbandoned` when nobody is there to answer any more.
        """
        ...


class OracleHelper:
    """Answers with the expert's action τ(t); None (halt) if the expert's action is not in C(t)."""

    def ask(self, request: HelpRequest) -> int | None:
        a = request.expert_action
        return a if a is not None and a in request.candidates else None


def describe_request(request: HelpRequest) -> str:
    """The text a person reads before answering: the scene, then C(t) (members first, marked ``*``)."""
    lines = [f"\nStep {request.t + 1}: the planner is not sure. Mission: {request.mission}"]
    if request.scene is not None:
        lines.append(request.scene.text())
    done = ", ".join(ACTIONS[a] for a in request.history) or "none yet"
    lines.append(f"  actions so far ({len(request.history)}): {done}")
    lines.append("  the planner's prediction set C(t) (* = in the set):")
    others = [a for a in range(NUM_ACTIONS) if a not in request.candidates]
    for a in sorted(request.candidates, key=lambda a: -request.probs[a]):
        lines.append(f"  * {a}: {ACTIONS[a]:<15} confidence {request.probs[a]:.2f}")
    for a in others:
        lines.append(f"    {a}: {ACTIONS[a]:<15} confidence {request.probs[a]:.2f}  (outside the set)")
    return "\n".join(lines)


class TerminalHelper:
    """Asks a person at the terminal: shows the scene and C(t), reads an action 0..5 or "none" to halt.

    Members of C(t) are listed first and marked; an action outside the set may be chosen too.
    """

    def __init__(self, read: Callable[[str], str] | None = None, out: TextIO | None = None):
        self.read = read  # None: the builtin input(), looked up when asking
        self.out = out

    def ask(self, request: HelpRequest) -> int | None:
        out = self.out or sys.stdout
        print(describe_request(request), file=out, flush=True)
        members = "/".join(str(a) for a in request.candidates)
        while True:
            try:
                answer = (
                    (self.read or input)(
                        f"Which action is right? [{members} in the set, any of 0-5, or 'none' to stop the robot]: "
                    )
                    .strip()
                    .lower()
                )
            except EOFError:
                return None
            if answer in ("none", "n", "stop", "q", "quit"):
                return None
            if answer.isdigit() and 0 <= int(answer) < NUM_ACTIONS:
                if int(answer) not in request.candidates:
                    print(f"  {answer} ({ACTIONS[int(answer)]}) is outside the set; executing it", file=out)
                return int(answer)
            print(f"  please type one of {members} (or another action 0-5) or 'none'", file=out)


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
