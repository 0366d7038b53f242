"""Expert plans τ from minigrid's ``BabyAIBot`` (paper §2, "Calibration dataset": correct plans).

The bot drives a fresh env; a plan is kept only if replaying its actions in *another* fresh env,
made with ``gymnasium.make(env_id)`` and ``reset(seed=seed)``, completes the mission (positive
reward) exactly at its last action and within ``horizon_cap`` steps. Otherwise the scenario is
rejected with a reason (see :data:`REJECT_REASONS`) and the caller tries the next seed.

The bot is given the whole grid (its visibility mask is all True), as the LLM is in the prompt,
so plans contain no exploration moves that the fully observed text could not explain.
"""

from __future__ import annotations

from typing import Any

import gymnasium
from minigrid.utils.baby_ai_bot import BabyAIBot

import cofine.envs.registry  # noqa: F401  (registers the gymnasium ids make_env opens)
from cofine.actions import NUM_ACTIONS
from cofine.envs.percepts import percepts

REJECT_REASONS: tuple[str, ...] = (
    "bot_error",  # the bot raised (e.g. AssertionError in GoNextTo); recorded as bot_error:<Exception>
    "bot_gave_up",  # the bot answered `done` (or another action outside 0..5) before success
    "mission_failed",  # the episode terminated without reward
    "horizon_cap",  # no success within horizon_cap steps (or the env's own step limit)
    "replay_failed",  # the plan did not succeed when replayed from (env_id, seed)
)


class PlanRejected(Exception):
    """A scenario whose expert plan cannot be used; ``reason`` is one of REJECT_REASONS."""

    def __init__(self, reason: str):
        super().__init__(reason)
        self.reason = reason


class FullyObservedBot(BabyAIBot):
    """``BabyAIBot`` that sees the whole grid from the start (no exploration, no obs parsing)."""

    def __init__(self, env: Any):
        super().__init__(env)
        self.vis_mask[:] = True

    def _process_obs(self) -> None:  # everything is already visible
        return None


_ENVS: dict[tuple[str, str], Any] = {}


def make_env(env_id: str, role: str = "replay") -> Any:
    """A per-process cached ``gymnasium.make(env_id)``, one instance per role ("replay" / "bot").

    Every use starts with ``reset(seed=...)``, which regenerates the whole scenario, so a cached
    instance is as fresh as a new one; the bot and the replay never share an instance.
    """
    if (env_id, role) not in _ENVS:
        _ENVS[env_id, role] = gymnasium.make(env_id)
    return _ENVS[env_id, role]


def solve(env_id: str, seed: int, horizon_cap: int = 64) -> tuple[list[int], list[dict], Any]:
    """Expert plan of scenario (env_id, seed), checked by replay: ``(actions, steps, replay_env)``.

    Raises :class:`PlanRejected` if the scenario cannot be used.
    """
    actions = expert_actions(make_env(env_id, "bot").unwrapped, seed, horizon_cap)
    env, steps = replay(env_id, seed, actions)
    return actions, steps, env


def expert_actions(env: Any, seed: int, horizon_cap: int) -> list[int]:
    """Run the bot on ``env.reset(seed=seed)``; the action list, or raise :class:`PlanRejected`."""
    env.reset(seed=seed)
    try:
        bot = FullyObservedBot(env)
    except Exception as e:  # noqa: BLE001 - the bot's failures are data, not bugs
        raise PlanRejected(f"bot_error:{type(e).__name__}") from e
    actions: list[int] = []
    while True:
        if len(actions) >= horizon_cap:
            raise PlanRejected("horizon_cap")
        try:
            action = bot.replan()
        except Exception as e:  # noqa: BLE001
            raise PlanRejected(f"bot_error:{type(e).__name__}") from e
        action = int(action)
        if not 0 <= action < NUM_ACTIONS:
            raise PlanRejected("bot_gave_up")
        _, reward, terminated, truncated, _ = env.step(action)
        actions.append(action)
        if terminated:
            if reward > 0:
                return actions
            raise PlanRejected("mission_failed")
        if truncated:
            raise PlanRejected("horizon_cap")


def replay(env_id: str, seed: int, actions: list[int]) -> tuple[Any, list[dict]]:
    """Replay ``actions`` from ``(env_id, seed)``; returns (env, steps) with the percepts before each.

    Raises :class:`PlanRejected` ("replay_failed") unless the last action, and only it, succeeds.
    """
    env = make_env(env_id)
    env.reset(seed=seed)
    steps: list[dict] = []
    for t, action in enumerate(actions):
        seen, carrying = percepts(env)
        steps.append({"percepts": seen, "carrying": carrying})
        _, reward, terminated, truncated, _ = env.step(action)
        last = t == len(actions) - 1
        if terminated or truncated:
            if last and terminated and reward > 0:
                return env, steps
            raise PlanRejected("replay_failed")
    raise PlanRejected("replay_failed")
