"""Scenario distributions D (``babyai``) and D′ (``minicity``), percepts, expert plans, datasets.

Importing this package registers the gymnasium ids (namespace ``cofine``)::

    cofine/BabyAI-v0                 family drawn uniformly by the env's RNG
    cofine/BabyAI-<Family>-v0        Family in GoTo, PickUp, PickUpThenGoTo, PutNext
    cofine/MiniCity-v0, cofine/MiniCity-<Family>-v0

``gymnasium.make(env_id).reset(seed=s)`` reproduces a scenario exactly. Without importing cofine
first, use ``gymnasium.make("cofine.envs:cofine/BabyAI-v0")``.
"""

from __future__ import annotations

import gymnasium

from cofine.envs.levels import FAMILIES, BabyAILevel, MiniCityLevel
from cofine.envs.objects import DISTRIBUTIONS, display_name
from cofine.envs.percepts import percepts

_PREFIX = {"babyai": "BabyAI", "minicity": "MiniCity"}
_ENTRY = {"babyai": "cofine.envs.levels:BabyAILevel", "minicity": "cofine.envs.levels:MiniCityLevel"}


def env_id(distribution: str, family: str | None = None) -> str:
    """The registered gymnasium id of a distribution, optionally restricted to one family."""
    name = _PREFIX[distribution] + (f"-{family}" if family else "")
    return f"cofine/{name}-v0"


def _register() -> None:
    for dist in DISTRIBUTIONS:
        for family in (None, *FAMILIES):
            eid = env_id(dist, family)
            if eid not in gymnasium.registry:
                gymnasium.register(id=eid, entry_point=_ENTRY[dist], kwargs={"family": family})


_register()

from cofine.envs.dataset import generate_dataset  # noqa: E402  (needs the registration above)

__all__ = [
    "DISTRIBUTIONS",
    "FAMILIES",
    "BabyAILevel",
    "MiniCityLevel",
    "display_name",
    "env_id",
    "generate_dataset",
    "percepts",
]
