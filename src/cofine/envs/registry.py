"""The gymnasium ids of the scenario families (namespace ``cofine``), registered on import::

    cofine/BabyAI-v0                 family drawn uniformly by the env's RNG
    cofine/BabyAI-<Family>-v0        Family in GoTo, PickUp, PickUpThenGoTo, PutNext
    cofine/MiniCity-v0, cofine/MiniCity-<Family>-v0

``gymnasium.make(env_id).reset(seed=s)`` reproduces a scenario exactly.
"""

from __future__ import annotations

import gymnasium

from cofine.envs.levels import FAMILIES
from cofine.envs.objects import DISTRIBUTIONS
from cofine.errors import CofineError

_PREFIX = {"babyai": "BabyAI", "minicity": "MiniCity"}
_ENTRY = {"babyai": "cofine.envs.levels:BabyAILevel", "minicity": "cofine.envs.levels:MiniCityLevel"}


def env_id(distribution: str, family: str | None = None) -> str:
    """The registered gymnasium id of a distribution, optionally restricted to one family."""
    name = _PREFIX[distribution] + (f"-{family}" if family else "")
    return f"cofine/{name}-v0"


def env_ids() -> list[str]:
    """Every env id cofine registers (a distribution, optionally one family)."""
    return [env_id(dist, family) for dist in DISTRIBUTIONS for family in (None, *FAMILIES)]


def check_env_id(eid: object, where: str) -> str:
    """``eid`` if it is one of cofine's env ids, else a CofineError: gymnasium would make any other
    registered env (CartPole-v1, ...), which has no grid, mission or expert."""
    if eid not in env_ids():
        raise CofineError(
            f"{where}: env_id {eid!r} is not one of cofine's environments (cofine/BabyAI-<Family>-v0, "
            "cofine/MiniCity-<Family>-v0, ...); regenerate it with `cofine data generate`"
        )
    return str(eid)


def register_all() -> None:
    """Register every (distribution, family) id that gymnasium does not hold yet (idempotent)."""
    for dist in DISTRIBUTIONS:
        for family in (None, *FAMILIES):
            eid = env_id(dist, family)
            if eid not in gymnasium.registry:
                gymnasium.register(id=eid, entry_point=_ENTRY[dist], kwargs={"family": family})


register_all()
