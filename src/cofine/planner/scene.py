"""What the person who helps sees: a snapshot of the robot's scene at a help request.

:func:`scene_of` reads a live minigrid env and returns a :class:`Scene`: the grid as text (one
character per cell, the robot as an arrow showing its heading, every object labelled by a letter with a
legend of display names and egocentric offsets), the robot's position and heading, the mission and the
carried object. :meth:`Scene.frame` renders minigrid's RGB image of the same grid on demand.

minigrid's own ``pprint_grid`` is not used for the text: it prints minigrid's internal types (a
minicity "yellow car" would read ``BY``), codes green and grey both as ``G``, and fails on objects
without a short code; a person must read the display names the LLM reads.
"""

from __future__ import annotations

import string
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from cofine.prompts.observation import offset_parts

# minigrid's agent_dir: 0 = +x (east), 1 = +y (south, down the screen), 2 = west, 3 = north
HEADINGS: tuple[str, ...] = ("east (right)", "south (down)", "west (left)", "north (up)")
ARROWS: tuple[str, ...] = (">", "v", "<", "^")
WALL, EMPTY = "#", "."


@dataclass(frozen=True)
class Scene:
    """The robot's situation at one decision, for a human helper (text and, on demand, an image)."""

    mission: str
    position: tuple[int, int]  # (x, y): column, row of the grid (0, 0 top left)
    heading: int  # minigrid agent_dir, index into HEADINGS
    carrying: str | None
    grid: tuple[str, ...]  # text rows, see render_grid
    legend: tuple[str, ...]  # "A = red ball (2 ahead, 1 left)", ...
    frame_fn: Callable[[], np.ndarray] | None = field(default=None, repr=False, compare=False)

    @property
    def heading_name(self) -> str:
        return HEADINGS[self.heading]

    def frame(self) -> np.ndarray | None:
        """minigrid's RGB render of the grid (H, W, 3) uint8, or None when the scene has no env."""
        return None if self.frame_fn is None else np.asarray(self.frame_fn(), dtype=np.uint8)

    def text(self) -> str:
        """The grid with column and row numbers, then the legend and the robot's state."""
        width = len(self.grid[0]) // 2 if self.grid else 0
        head = "    " + " ".join(f"{x % 10}" for x in range(width))
        rows = [f"{y:>3} {row}" for y, row in enumerate(self.grid)]
        x, y = self.position
        robot = f"{ARROWS[self.heading]} = the robot at column {x}, row {y}, facing {self.heading_name}"
        carry = f"carrying: {self.carrying or 'nothing'}"
        return "\n".join([head, *rows, f"  {robot}; {carry}", *(f"  {line}" for line in self.legend)])


def _offset(forward: int, right: int) -> str:
    return ", ".join(offset_parts(forward, right, ahead=("ahead", "behind"))) or "here"


def render_grid(env: Any) -> tuple[tuple[str, ...], tuple[str, ...]]:
    """Text rows of a live minigrid env and the legend of its labelled objects.

    Each cell is one character followed by a space: ``#`` wall, ``.`` empty floor, the robot's
    heading arrow, or a letter A, B, ... for each other object in reading order; the legend names
    each letter's object (display names of the env's distribution) and its offset from the robot.
    """
    from cofine.envs.objects import display_name

    u = env.unwrapped
    distribution = getattr(u, "distribution", "babyai")
    ax, ay = (int(v) for v in u.agent_pos)
    dx, dy = (int(v) for v in u.dir_vec)
    rx, ry = -dy, dx  # minigrid's right_vec
    labels = iter(string.ascii_uppercase + string.ascii_lowercase)
    rows, legend = [], []
    for y in range(u.grid.height):
        row = []
        for x in range(u.grid.width):
            cell = u.grid.get(x, y)
            if (x, y) == (ax, ay):
                row.append(ARROWS[int(u.agent_dir)])
            elif cell is None:
                row.append(EMPTY)
            elif cell.type == "wall":
                row.append(WALL)
            else:
                label = next(labels, "?")
                vx, vy = x - ax, y - ay
                where = _offset(vx * dx + vy * dy, vx * rx + vy * ry)
                legend.append(f"{label} = {display_name(cell, distribution)} ({where})")
                row.append(label)
        rows.append(" ".join(row) + " ")
    return tuple(rows), tuple(legend)


def scene_of(env: Any, tile_size: int = 32) -> Scene:
    """The :class:`Scene` of a live minigrid env (a gymnasium wrapper is fine)."""
    from cofine.envs.objects import display_name

    u = env.unwrapped
    grid, legend = render_grid(env)
    distribution = getattr(u, "distribution", "babyai")
    carrying = display_name(u.carrying, distribution) if u.carrying is not None else None
    return Scene(
        mission=str(u.mission),
        position=(int(u.agent_pos[0]), int(u.agent_pos[1])),
        heading=int(u.agent_dir),
        carrying=carrying,
        grid=grid,
        legend=legend,
        frame_fn=lambda: u.get_frame(highlight=False, tile_size=tile_size),
    )
