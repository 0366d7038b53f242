"""Object vocabulary of the two scenario distributions and their display names.

D (``babyai``, paper §4.1) uses minigrid's own objects: keys, balls, boxes and doors of six colours.
D′ (``minicity``, paper §4.4) shows traffic cones, fire hydrants and cars of six colours; underneath,
each is a minigrid object type (so ``BabyAIBot`` and the verifier work unchanged), and every text a
user or an LLM sees uses the display names of :data:`DISPLAY` — never minigrid's internal names.
"""

from __future__ import annotations

from minigrid.core.constants import COLOR_NAMES
from minigrid.core.world_object import WorldObj

from cofine.errors import CofineError

DISTRIBUTIONS: tuple[str, ...] = ("babyai", "minicity")
COLORS: tuple[str, ...] = tuple(COLOR_NAMES)  # red, green, blue, purple, yellow, grey

# Display names: distribution -> minigrid type -> template ({color}, {state} = open/closed/locked).
DISPLAY: dict[str, dict[str, str]] = {
    "babyai": {
        "wall": "wall",
        "key": "{color} key",
        "ball": "{color} ball",
        "box": "{color} box",
        "door": "{state} {color} door",
    },
    "minicity": {
        "wall": "wall",
        "key": "traffic cone",
        "ball": "fire hydrant",
        "box": "{color} car",
    },
}

# Names used inside missions ("go to the red car"); doors are named without their state.
MISSION_NOUN: dict[str, dict[str, str]] = {
    "babyai": {"key": "{color} key", "ball": "{color} ball", "box": "{color} box", "door": "{color} door"},
    "minicity": {"key": "traffic cone", "ball": "fire hydrant", "box": "{color} car"},
}

# Objects a level may place: distribution -> [(minigrid type, fixed colour or None = any of COLORS)].
# minicity: cone -> key (always yellow), hydrant -> ball (always red), car -> box (any colour).
PLACEABLE: dict[str, tuple[tuple[str, str | None], ...]] = {
    "babyai": (("key", None), ("ball", None), ("box", None)),
    "minicity": (("key", "yellow"), ("ball", "red"), ("box", None)),
}


def check_distribution(distribution: str) -> str:
    """Return ``distribution`` if known, else raise a one-line :class:`CofineError`."""
    if distribution not in DISTRIBUTIONS:
        raise CofineError(f"unknown distribution {distribution!r}; choose one of {', '.join(DISTRIBUTIONS)}")
    return distribution


def door_state(obj: WorldObj) -> str:
    """``open``, ``locked`` or ``closed`` for a minigrid door."""
    if getattr(obj, "is_open", False):
        return "open"
    return "locked" if getattr(obj, "is_locked", False) else "closed"


def display_name(world_obj: WorldObj, distribution: str = "babyai") -> str:
    """The name a user or the LLM sees for a grid object ("wall", "red ball", "fire hydrant", ...)."""
    try:
        template = DISPLAY[distribution][world_obj.type]
    except KeyError:
        raise ValueError(
            f"no display name for a {world_obj.type!r} in distribution {distribution!r}"
        ) from None
    state = door_state(world_obj) if world_obj.type == "door" else ""
    return template.format(color=world_obj.color, state=state)


def mission_noun(obj_type: str, color: str | None, distribution: str) -> str:
    """The noun phrase (without article) for an object description in a mission."""
    template = MISSION_NOUN[distribution][obj_type]
    return template.format(color=color or "")
