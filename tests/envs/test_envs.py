"""Scenario distributions: gymnasium ids, reproducibility, grid sizes, vocabulary, mission forms."""

from __future__ import annotations

from collections import Counter

import gymnasium
import numpy as np
import pytest
from minigrid.envs.babyai.core.verifier import AfterInstr, BeforeInstr

from cofine.envs import DISTRIBUTIONS, FAMILIES, env_id, percepts
from cofine.envs.objects import COLORS


def snapshot(env) -> tuple:
    u = env.unwrapped
    return (u.mission, u.mission_family, u.grid.encode().tobytes(), tuple(u.agent_pos), u.agent_dir)


def test_ids_registered():
    for dist in DISTRIBUTIONS:
        for family in (None, *FAMILIES):
            assert env_id(dist, family) in gymnasium.registry
    assert env_id("babyai") == "cofine/BabyAI-v0"
    assert env_id("minicity", "PutNext") == "cofine/MiniCity-PutNext-v0"


@pytest.mark.parametrize("eid", ["cofine/BabyAI-v0", "cofine/MiniCity-PickUpThenGoTo-v0"])
def test_reset_seed_reproduces_exactly(eid):
    a, b = gymnasium.make(eid), gymnasium.make(eid)
    for seed in (0, 1, 12345):
        a.reset(seed=seed)
        b.reset(seed=99)
        b.reset(seed=seed)
        assert snapshot(a) == snapshot(b)
    a.reset(seed=1)
    b.reset(seed=2)
    assert snapshot(a) != snapshot(b)


def test_mixed_env_draws_every_family():
    env = gymnasium.make("cofine/BabyAI-v0")
    counts = Counter()
    for seed in range(80):
        env.reset(seed=seed)
        counts[env.unwrapped.mission_family] += 1
    assert set(counts) == set(FAMILIES) and min(counts.values()) >= 8


def test_babyai_grid_and_objects():
    env = gymnasium.make("cofine/BabyAI-v0")
    types, doors = Counter(), 0
    for seed in range(60):
        env.reset(seed=seed)
        u = env.unwrapped
        assert (u.grid.width, u.grid.height) == (8, 8)
        for x in range(8):
            for y in range(8):
                cell = u.grid.get(x, y)
                border = x in (0, 7) or y in (0, 7)
                if border:
                    assert cell is not None and cell.type in ("wall", "door")
                    doors += cell.type == "door"
                elif cell is not None:
                    types[cell.type] += 1
                    assert cell.color in COLORS
    assert set(types) == {"key", "ball", "box"} and doors > 0


def test_minicity_grid_size_and_vocabulary():
    env = gymnasium.make("cofine/MiniCity-v0")
    names = set()
    for seed in range(100):
        env.reset(seed=seed)
        u = env.unwrapped
        assert (u.grid.width, u.grid.height) == (7, 5)  # 3 x 5 navigable inside a one-cell wall
        interior = [(x, y) for x in range(1, 6) for y in range(1, 4)]
        assert len(interior) == 15
        for x in range(7):
            for y in range(5):
                if (x, y) not in interior:
                    assert u.grid.get(x, y).type == "wall"
        assert 1 <= u.agent_pos[0] <= 5 and 1 <= u.agent_pos[1] <= 3
        seen, carrying = percepts(env)
        text = u.mission + " " + " ".join(name for name, _, _ in seen)
        for word in ("key", "ball", "box", "door"):
            assert word not in text, (seed, text)
        names.update(name for name, _, _ in seen)
    cars = {n for n in names if n.endswith(" car")}
    assert {"wall", "traffic cone", "fire hydrant"} <= names and len(cars) == 6
    assert names == {"wall", "traffic cone", "fire hydrant"} | {f"{c} car" for c in COLORS}


def test_pickup_then_goto_uses_both_surface_forms():
    env = gymnasium.make("cofine/BabyAI-PickUpThenGoTo-v0")
    forms = Counter()
    for seed in range(40):
        env.reset(seed=seed)
        instr, mission = env.unwrapped.instrs, env.unwrapped.mission
        if isinstance(instr, BeforeInstr):
            assert mission.startswith("pick up ") and ", then go to " in mission
            forms["before"] += 1
        else:
            assert isinstance(instr, AfterInstr)
            assert mission.startswith("go to ") and " after you pick up " in mission
            forms["after"] += 1
    assert forms["before"] >= 5 and forms["after"] >= 5


def test_minicity_mission_uses_display_names():
    env = gymnasium.make("cofine/MiniCity-PutNext-v0")
    missions = set()
    for seed in range(30):
        env.reset(seed=seed)
        missions.add(env.unwrapped.mission)
    assert all(m.startswith("put ") and " next to " in m for m in missions)
    joined = " ".join(missions)
    assert "car" in joined and ("traffic cone" in joined or "fire hydrant" in joined)


def test_agent_never_steps_onto_the_border():
    """Doors in the outer wall can be opened but lead nowhere: forward into them is a no-op."""
    env = gymnasium.make("cofine/BabyAI-GoTo-v0")
    for seed in range(200):
        env.reset(seed=seed)
        u = env.unwrapped
        door = next((c for c in u.grid.grid if c is not None and c.type == "door"), None)
        if door is not None:
            break
    x, y = door.cur_pos
    inside = (min(max(x, 1), 6), min(max(y, 1), 6))
    u.grid.set(*inside, None)
    u.agent_pos = inside
    u.agent_dir = next(d for d in range(4) if tuple(np.add(inside, _vec(d))) == (x, y))
    door.is_open = True
    env.step(u.actions.forward)
    assert tuple(u.agent_pos) == inside
    env.step(u.actions.toggle)  # closes it again; nothing crashes
    assert not door.is_open


def _vec(d: int) -> tuple[int, int]:
    return [(1, 0), (0, 1), (-1, 0), (0, -1)][d]
