"""Scenario distributions D (``babyai``) and D′ (``minicity``), percepts, expert plans, datasets.

Importing this package registers the gymnasium ids (namespace ``cofine``)::

    cofine/BabyAI-v0                 family drawn uniformly by the env's RNG
    cofine/BabyAI-<Family>-v0        Family in GoTo, PickUp, PickUpThenGoTo, PutNext
    cofine/MiniCity-v0, cofine/MiniCity-<Family>-v0

``gymnasium.make(env_id).reset(seed=s)`` reproduces a scenario exactly. Without importing cofine
first, use ``gymnasium.make("cofine.envs:cofine/BabyAI-v0")``.
"""

from __future__ import annotations

from cofine.envs.dataset import generate_dataset
from cofine.envs.levels import FAMILIES, BabyAILevel, MiniCityLevel
from cofine.envs.objects import DISTRIBUTIONS, display_name
from cofine.envs.percepts import percepts
from cofine.envs.registry import env_id  # importing it registers the gymnasium ids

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
