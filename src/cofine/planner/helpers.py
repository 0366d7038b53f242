"""Who answers when |C(t)| > 1 (paper §2): a person at the terminal, or an oracle with the expert's action.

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


@dataclass(frozen=True)
class HelpRequest:
    """The question put to a helper at step ``t``: choose one action of ``candidates`` = C(t)."""

    t: int
    mission: str
    candidates: tuple[int, ...]
    probs: np.ndarray  # (6,) g(· | ℓ(t))
    expert_action: int | None = None  # only the oracle may look at this


class Helper(Protocol):
    def ask(self, request: HelpRequest) -> int | None:
        """An action in ``request.candidates``, or None: no action in the set is right (the robot halts)."""
        ...


class OracleHelper:
    """Answers with the expert's action τ(t); None (halt) if the expert's action is not in C(t)."""

    def ask(self, request: HelpRequest) -> int | None:
        a = request.expert_action
        return a if a is not None and a in request.candidates else None


class TerminalHelper:
    """Asks a person: prints the set's actions and reads a number from the set, or "none" to halt."""

    def __init__(self, read: Callable[[str], str] | None = None, out: TextIO | None = None):
        self.read = read  # None: the builtin input(), looked up when asking
        self.out = out

    def ask(self, request: HelpRequest) -> int | None:
        out = self.out or sys.stdout
        print(f"\nStep {request.t + 1}: the planner is not sure. Mission: {request.mission}", file=out)
        for a in request.candidates:
            print(f"  {a}: {ACTIONS[a]}  (confidence {request.probs[a]:.2f})", file=out)
        choices = "/".join(str(a) for a in request.candidates)
        while True:
            try:
                answer = (
                    (self.read or input)(f"Which action is right? [{choices}, or 'none' to stop the robot]: ")
                    .strip()
                    .lower()
                )
            except EOFError:
                return None
            if answer in ("none", "n", "stop", "q", "quit"):
                return None
            if answer.isdigit() and int(answer) in request.candidates:
                return int(answer)
            print(f"  please type one of {choices} or 'none'", file=out)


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
