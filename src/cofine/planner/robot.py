"""BabyAI robots as planner tasks: a small observe/execute interface and its minigrid simulator.

A BabyAI-style robot's driver implements :class:`Robot` (``observe`` and ``execute`` over the six
actions); :class:`RobotTask` makes it a :class:`cofine.planner.Task` (Appendix A's prompts from
``cofine.prompts``, the six actions as options, an optional BabyAIBot expert). :class:`SimRobot` runs a
registered cofine gymnasium env (docs/contracts.md) and is both a Robot and a Task. Another kind of
problem implements :class:`cofine.planner.Task` directly.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Protocol, runtime_checkable

import numpy as np

from cofine.actions import ACTIONS, NUM_ACTIONS
from cofine.errors import CofineError


@dataclass(frozen=True)
class Observation:
    """What the prompt ℓ(t) needs: the mission and the egocentric percepts (docs/contracts.md)."""

    mission: str
    percepts: list[list]  # [[display_name, forward, right], ...]
    carrying: str | None

    def as_step(self) -> dict:
        """The ``steps[t]`` record form that ``cofine.prompts.build_prompt`` takes."""
        return {"percepts": self.percepts, "carrying": self.carrying}


@dataclass(frozen=True)
class StepResult:
    """Outcome of one executed action: ``done`` ends the episode, ``success`` = mission accomplished."""

    done: bool
    success: bool
    reward: float = 0.0
    truncated: bool = False


@runtime_checkable
class Robot(Protocol):
    """What the planner drives. ``execute`` takes an action index 0..5 (cofine.actions.ACTIONS)."""

    def observe(self) -> Observation: ...

    def execute(self, action: int) -> StepResult: ...


class BabyAITask:
    """The :class:`cofine.planner.Task` members of a BabyAI robot, over its ``observe`` and ``execute``.

    Options: the six actions (labels "0".."5"); prompt: ``cofine.prompts.build_prompt`` in ``style``
    over the mission, the current percepts and the actions taken so far; ``expert()``: the
    :class:`~cofine.planner.helpers.BotExpert`'s action (asked once per step), or None without one.
    """

    options: tuple[str, ...] = ACTIONS
    style: str = "paper"
    advisor: Any = None  # a BotExpert (anything with suggest(executed) -> int | None), or None
    task_done = success = truncated = False

    def observe(self) -> Observation:
        raise NotImplementedError

    def execute(self, action: int) -> StepResult:
        raise NotImplementedError

    def _start(self) -> None:
        """The state of a fresh episode, from the robot's current observation."""
        self.actions: list[int] = []
        self._obs: Observation | None = self.observe()
        self._suggested: tuple[int, int | None] | None = None  # (step, the expert's action there)
        self.task_done = self.success = self.truncated = False

    @property
    def obs(self) -> Observation:
        if getattr(self, "_obs", None) is None:
            self._start()
        return self._obs  # type: ignore[return-value]

    @property
    def mission(self) -> str:
        return self.obs.mission

    @property
    def prompt(self) -> str:
        from cofine.prompts import build_prompt

        obs = self.obs
        return build_prompt(obs.mission, obs.as_step(), self.actions, len(self.actions), self.style)

    def expert(self) -> int | None:
        t = len(self.actions)
        if self.advisor is None:
            return None
        if self._suggested is None or self._suggested[0] != t:  # the bot is told each executed action once
            self._suggested = (t, self.advisor.suggest(self.actions[-1] if self.actions else None))
        return self._suggested[1]

    def step(self, index: int) -> StepResult:
        self.obs  # noqa: B018 - starts the episode if nothing has yet
        result = self.execute(int(index))
        self.actions.append(int(index))
        if result.done:
            self.task_done, self.success, self.truncated = True, bool(result.success), bool(result.truncated)
        else:
            self._obs = self.observe()
        return result


class RobotTask(BabyAITask):
    """Any :class:`Robot` as a :class:`cofine.planner.Task` (see :class:`BabyAITask`).

    A Robot cannot be reset, so ``reset()`` starts the episode from where the robot is now.
    ``env_id``, ``seed``, ``family``, ``scene()`` and ``frame()`` are the robot's, where it has them.
    """

    def __init__(self, robot: Robot, style: str = "paper", expert: Any = None):
        self.robot, self.style, self.advisor = robot, style, expert
        self.env_id = getattr(robot, "env_id", None)
        self.seed = getattr(robot, "seed", None)
        self.family = getattr(robot, "family", None)
        if hasattr(robot, "scene"):
            self.scene = robot.scene
        if hasattr(robot, "frame"):
            self.frame = robot.frame

    def observe(self) -> Observation:
        return self.robot.observe()

    def execute(self, action: int) -> StepResult:
        return self.robot.execute(action)

    def reset(self) -> None:
        self._start()

    @property
    def done(self) -> bool:
        return self.task_done


class SimRobot(BabyAITask):
    """A :class:`Robot` over ``gymnasium.make(env_id).reset(seed=seed)`` (a registered cofine env), and a
    :class:`cofine.planner.Task` (:class:`BabyAITask`: prompts in ``style``; with ``expert=True`` a
    BabyAIBot advises each step, which is ``expert()``).

    With ``render=True`` the env is made with ``render_mode="rgb_array"`` and :meth:`frame` returns
    the grid image (H, W, 3) uint8. ``reset()`` puts the env back to ``seed``'s start.
    """

    def __init__(
        self, env_id: str, seed: int, render: bool = False, style: str = "paper", expert: bool = False
    ):
        import gymnasium

        import cofine.envs  # noqa: F401  (registers the cofine/ ids)

        try:
            self.env: Any = gymnasium.make(env_id, render_mode="rgb_array" if render else None)
        except gymnasium.error.Error as e:
            raise CofineError(
                f"unknown environment {env_id!r} ({e}); use a cofine/ id, e.g. cofine/BabyAI-v0"
            ) from None
        self.env_id, self.seed, self.rendering = env_id, int(seed), render
        self.style, self.with_expert = style, expert
        self._fresh = False
        self.reset()

    def reset(self) -> None:
        """The scenario's start (the env reset to ``seed``, a new expert); nothing to do on a fresh one."""
        if self._fresh:
            return
        self.env.reset(seed=self.seed)
        self.done = False
        if self.with_expert:
            from cofine.planner.helpers import BotExpert

            self.advisor = BotExpert(self.env)
        self._obs = None  # observed when the first step is read
        self._fresh = True

    @property
    def family(self) -> str | None:
        return getattr(self.env.unwrapped, "mission_family", None)

    def observe(self) -> Observation:
        from cofine.envs import percepts

        seen, carrying = percepts(self.env)
        return Observation(mission=str(self.env.unwrapped.mission), percepts=seen, carrying=carrying)

    def execute(self, action: int) -> StepResult:
        if not 0 <= int(action) < NUM_ACTIONS:
            raise ValueError(f"action {action} is outside 0..{NUM_ACTIONS - 1}")
        if self.done:
            raise RuntimeError("the episode is over; make a new SimRobot")
        self._fresh = False
        _, reward, terminated, truncated, _ = self.env.step(int(action))
        self.done = bool(terminated or truncated)
        return StepResult(
            done=self.done,
            success=bool(terminated and reward > 0),
            reward=float(reward),
            truncated=bool(truncated),
        )

    def frame(self) -> np.ndarray | None:
        """The current rgb frame (H, W, 3) uint8, or None when not rendering."""
        if not self.rendering:
            return None
        get_frame = getattr(self.env.unwrapped, "get_frame", None)
        if get_frame is not None:  # minigrid: the whole grid, without the partial-view highlight
            return np.asarray(get_frame(highlight=False))
        return np.asarray(self.env.render())

    def scene(self):
        """What a human helper sees now (:class:`cofine.planner.scene.Scene`): text grid, heading, image."""
        from cofine.planner.scene import scene_of

        return scene_of(self.env)

    def close(self) -> None:
        self.env.close()
