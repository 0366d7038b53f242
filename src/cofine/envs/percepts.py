"""What the agent perceives: the whole grid in its egocentric frame (paper §4.1 (2), Appendix A).

A percept is ``[display_name, forward, right]`` for every non-empty cell except the agent's own:
``forward`` > 0 is ahead of the agent, < 0 behind it; ``right`` > 0 is to its right, < 0 to its left.

Order (as in Appendix A's example): by ``right`` ascending (the leftmost column first), then by
``forward`` ascending (from back to front). The grid is fully observed: nothing is occluded.
"""

from __future__ import annotations

from typing import Any

from cofine.envs.objects import display_name


def percepts(env: Any) -> tuple[list[list], str | None]:
    """Percepts and carried object of a live minigrid env (a gymnasium wrapper is fine).

    Returns ``(percepts, carrying)``: the sorted ``[name, forward, right]`` lists and the display
    name of the carried object, or None. Works on any minigrid env; the display names are those of
    ``env.unwrapped.distribution`` (``"babyai"`` when the env has none).
    """
    u = env.unwrapped
    distribution = getattr(u, "distribution", "babyai")
    grid = u.grid
    ax, ay = (int(v) for v in u.agent_pos)
    dx, dy = (int(v) for v in u.dir_vec)
    rx, ry = -dy, dx  # minigrid's right_vec
    out: list[list] = []
    cells = grid.grid  # row-major: index = y * width + x
    width = grid.width
    for idx, cell in enumerate(cells):
        if cell is None:
            continue
        x, y = idx % width, idx // width
        if x == ax and y == ay:
            continue
        vx, vy = x - ax, y - ay
        out.append([display_name(cell, distribution), vx * dx + vy * dy, vx * rx + vy * ry])
    out.sort(key=lambda p: (p[2], p[1]))
    carrying = display_name(u.carrying, distribution) if u.carrying is not None else None
    return out, carrying
