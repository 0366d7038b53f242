"""The robot behind the planner: a small observe/execute interface and its minigrid simulator implementation.

A real robot's driver implements :class:`Robot` (``observe`` and ``execute``); the planner loop needs
nothing else. :class:`SimRobot` runs a registered cofine gymnasium env (docs/contracts.md).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Protocol, runtime_checkable

import numpy as np

from cofine.actions import NUM_ACTIONS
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


class SimRobot:
    """A :class:`Robot` over ``gymnasium.make(env_id).reset(seed=seed)`` (a registered cofine env).

    With ``render=True`` the env is made with ``render_mode="rgb_array"`` and :meth:`frame` returns
    the grid image (H, W, 3) uint8.
    """

    def __init__(self, env_id: str, seed: int, render: bool = False):
        import gymnasium

        import cofine.envs  # noqa: F401  (registers the cofine/ ids)

        try:
            self.env: Any = gymnasium.make(env_id, render_mode="rgb_array" if render else None)
        except gymnasium.error.Error as e:
            raise CofineError(
                f"unknown environment {env_id!r} ({e}); use a cofine/ id, e.g. cofine/BabyAI-v0"
            ) from None
        self.env_id, self.seed, self.rendering = env_id, int(seed), render
        self.env.reset(seed=self.seed)
        self.done = False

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
