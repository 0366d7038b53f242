"""Text observations from percepts (paper §4.1 "Prompt Description" (2), Appendix A).

Two styles, registered in :data:`STYLES`:

``paper`` (default) — exactly Appendix A: one sentence per percept, in percept order::

    You see a wall 2 steps back and 1 step left. You see a red ball 4 steps forward and 1 step right.
    You see a blue box 5 steps right.

The forward/back part comes first, then left/right; a zero part is omitted; "1 step" is singular;
the article is "an" before a vowel ("You see an open red door ..."). If the agent carries an object,
a last sentence says so: "You carry a red ball." (nothing is said when it carries nothing, as in
Appendix A).

``compact`` — for CPU-scale runs (about a third of the tokens). The wall is summarised by its
distance in each of the four directions (the grid is a walled rectangle), then the other objects in
percept order, then what is carried::

    Walls: 2 back, 5 forward, 1 left, 6 right. Objects: red ball 4 forward 1 right; blue box 5 right.
    Carrying: nothing.

(``Objects: none.`` when there are none.)

``focus`` — ``compact`` with the mission's objects first and the cell in front stated, for
learnability at CPU scale: the decision mostly depends on where the mission's objects are
and on what is directly ahead, so those facts come first instead of having to be looked up in the
object list. Deterministic, computed from the percepts and the mission text only::

    Mission objects: red ball 4 forward 1 right; grey key 3 forward 2 right. In front: yellow key.
    Walls: 2 back, 5 forward, 1 left, 6 right. Objects: ...; Carrying: nothing.

A mission object is every visible object whose display name ends with a noun phrase of the mission
("red door" matches "closed red door"), in the order the mission names them, nearest first when
several match; a carried one reads "grey key carried"; one not visible reads "red ball not seen".
"In front" is the object or wall in the cell one step forward, or "empty".
"""

from __future__ import annotations

import functools
import re
from collections.abc import Callable, Sequence


def _article(name: str) -> str:
    return "an" if name[:1] in "aeiou" else "a"


def _steps(n: int) -> str:
    return f"{n} step" if n == 1 else f"{n} steps"


def offset_parts(forward: int, right: int, count=str, ahead: tuple[str, str] = ("forward", "back")) -> list[str]:
    """The non-zero parts of an egocentric offset: ['2 back', '1 left'] (``count`` writes the number)."""
    parts = []
    if forward:
        parts.append(f"{count(abs(forward))} {ahead[0] if forward > 0 else ahead[1]}")
    if right:
        parts.append(f"{count(abs(right))} {'right' if right > 0 else 'left'}")
    return parts


def paper_offset(forward: int, right: int) -> str:
    """'2 steps back and 1 step left', '4 steps forward', '5 steps right', ..."""
    return " and ".join(offset_parts(forward, right, _steps))


def paper_observation(percepts: Sequence[Sequence], carrying: str | None, mission: str = "") -> str:
    """Appendix A's observation text."""
    sentences = [f"You see {_article(name)} {name} {paper_offset(f, r)}." for name, f, r in percepts]
    if carrying:
        sentences.append(f"You carry {_article(carrying)} {carrying}.")
    return " ".join(sentences)


def compact_offset(forward: int, right: int) -> str:
    """'4 forward 1 right', '2 back', '5 right', ..."""
    return " ".join(offset_parts(forward, right))


def compact_observation(percepts: Sequence[Sequence], carrying: str | None, mission: str = "") -> str:
    """Walls as four distances, objects as 'red ball 4 forward 1 right', then what is carried."""
    walls = [(f, r) for name, f, r in percepts if name == "wall"]
    objects = [(name, f, r) for name, f, r in percepts if name != "wall"]
    text = []
    if walls:
        back = -min(f for f, _ in walls)
        fwd = max(f for f, _ in walls)
        left = -min(r for _, r in walls)
        right = max(r for _, r in walls)
        text.append(f"Walls: {back} back, {fwd} forward, {left} left, {right} right.")
    items = "; ".join(f"{name} {compact_offset(f, r)}" for name, f, r in objects)
    text.append(f"Objects: {items or 'none'}.")
    text.append(f"Carrying: {carrying or 'nothing'}.")
    return " ".join(text)


@functools.cache
def _noun_pattern() -> re.Pattern:
    """Every mission noun phrase of both distributions ("red ball", "traffic cone", ...), longest first."""
    from cofine.envs.objects import COLORS, MISSION_NOUN

    nouns = {t.format(color=c) for table in MISSION_NOUN.values() for t in table.values() for c in COLORS}
    return re.compile("|".join(re.escape(n) for n in sorted(nouns, key=len, reverse=True)))


def mission_nouns(mission: str) -> list[str]:
    """The object noun phrases of a mission in the order it names them, each once."""
    found: list[str] = []
    for m in _noun_pattern().finditer(mission):
        if m.group(0) not in found:
            found.append(m.group(0))
    return found


def focus_observation(percepts: Sequence[Sequence], carrying: str | None, mission: str = "") -> str:
    """Mission objects (with offsets) and the cell in front first, then the ``compact`` text."""
    parts = []
    for noun in mission_nouns(mission):
        hits = sorted((abs(f) + abs(r), f, r, name) for name, f, r in percepts if name.endswith(noun))
        if hits:
            parts += [f"{name} {compact_offset(f, r)}" for _, f, r, name in hits]
        elif carrying and carrying.endswith(noun):
            parts.append(f"{carrying} carried")
        else:
            parts.append(f"{noun} not seen")
    front = next((name for name, f, r in percepts if f == 1 and r == 0), "empty")
    head = f"Mission objects: {'; '.join(parts) or 'none'}. In front: {front}."
    return f"{head} {compact_observation(percepts, carrying)}"


Observe = Callable[[Sequence[Sequence], "str | None", str], str]
STYLES: dict[str, Observe] = {
    "paper": paper_observation,
    "compact": compact_observation,
    "focus": focus_observation,
}
