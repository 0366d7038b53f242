"""Percepts and observation sentences checked against hand-built grids."""

from __future__ import annotations

from pathlib import Path

import pytest
from minigrid.core.grid import Grid
from minigrid.core.world_object import Ball, Box, Door, Key

from cofine.envs import BabyAILevel, MiniCityLevel, display_name, percepts
from cofine.prompts import build_prompt, compact_observation, paper_observation

DATA = Path(__file__).parent / "data"
EAST, SOUTH, WEST, NORTH = 0, 1, 2, 3


def scene(objects: dict, agent: tuple[int, int], direction: int, carrying=None, cls=BabyAILevel, size=(8, 8)):
    """A live env whose grid is replaced by a walled rectangle holding ``objects`` {(x, y): obj}."""
    env = cls(family="GoTo")
    env.reset(seed=0)
    grid = Grid(*size)
    grid.wall_rect(0, 0, *size)
    for (x, y), obj in objects.items():
        grid.set(x, y, obj)
    env.grid = grid
    env.agent_pos = agent
    env.agent_dir = direction
    env.carrying = carrying
    return env


def objects_only(env):
    seen, carrying = percepts(env)
    return [p for p in seen if p[0] != "wall"], carrying


@pytest.mark.parametrize(
    "direction, pos, expected",
    [
        (EAST, (5, 3), ["red ball", 2, 0]),  # ahead when facing east (+x)
        (EAST, (3, 4), ["red ball", 0, 1]),  # right of east is south (+y)
        (EAST, (1, 3), ["red ball", -2, 0]),
        (EAST, (3, 1), ["red ball", 0, -2]),
        (SOUTH, (3, 5), ["red ball", 2, 0]),
        (SOUTH, (2, 3), ["red ball", 0, 1]),  # right of south is west
        (WEST, (4, 2), ["red ball", -1, 1]),  # behind and to the right (north) when facing west
        (NORTH, (2, 2), ["red ball", 1, -1]),
    ],
)
def test_egocentric_coordinates(direction, pos, expected):
    env = scene({pos: Ball("red")}, agent=(3, 3), direction=direction)
    assert objects_only(env) == ([expected], None)


@pytest.mark.parametrize(
    "forward, right, sentence",
    [
        (1, 0, "You see a red ball 1 step forward."),
        (3, 0, "You see a red ball 3 steps forward."),
        (-1, 0, "You see a red ball 1 step back."),
        (-2, 0, "You see a red ball 2 steps back."),
        (0, 1, "You see a red ball 1 step right."),
        (0, 5, "You see a red ball 5 steps right."),
        (0, -1, "You see a red ball 1 step left."),
        (0, -4, "You see a red ball 4 steps left."),
        (4, 1, "You see a red ball 4 steps forward and 1 step right."),
        (-2, -1, "You see a red ball 2 steps back and 1 step left."),
        (1, -3, "You see a red ball 1 step forward and 3 steps left."),
    ],
)
def test_paper_sentence_each_direction(forward, right, sentence):
    assert paper_observation([["red ball", forward, right]], None) == sentence


def test_sentences_from_hand_built_grid_and_carrying():
    # agent at (2, 2) facing east: key 2 ahead, box 1 back + 2 right, closed door in the top wall
    objs = {(4, 2): Key("grey"), (1, 4): Box("blue"), (2, 0): Door("green")}
    env = scene(objs, agent=(2, 2), direction=EAST, carrying=Ball("yellow"))
    seen, carrying = objects_only(env)
    assert seen == [["closed green door", 0, -2], ["grey key", 2, 0], ["blue box", -1, 2]]
    assert carrying == "yellow ball"
    assert paper_observation(seen, carrying) == (
        "You see a closed green door 2 steps left. You see a grey key 2 steps forward. "
        "You see a blue box 1 step back and 2 steps right. You carry a yellow ball."
    )
    assert paper_observation(seen, None).count("You carry") == 0


def test_door_states_and_article():
    door = Door("red", is_open=True)
    assert display_name(door) == "open red door"
    assert paper_observation([["open red door", 2, 0]], None) == "You see an open red door 2 steps forward."
    assert display_name(Door("red", is_locked=True)) == "locked red door"


def test_walls_cover_the_whole_grid_in_appendix_order():
    env = scene({}, agent=(1, 1), direction=SOUTH)
    seen, _ = percepts(env)
    assert len(seen) == 28 and {p[0] for p in seen} == {"wall"}
    keys = [(r, f) for _, f, r in seen]
    assert keys == sorted(keys)  # right ascending, then forward ascending


def test_appendix_a_observation_and_prompt_reproduced_from_a_grid():
    """The Appendix A scene rebuilt as a grid gives the paper's observation text verbatim."""
    # agent at (1, 5) facing north: forward = -y, right = +x (walls 1 left, 6 right, 2 back, 5 forward)
    objs = {
        (2, 1): Ball("red"), (3, 4): Key("yellow"), (3, 3): Ball("yellow"), (3, 2): Key("grey"),
        (4, 4): Ball("red"), (4, 1): Key("green"), (5, 6): Key("red"), (6, 5): Box("blue"),
        (6, 3): Box("green"), (6, 2): Ball("red"),
    }  # fmt: skip
    env = scene(objs, agent=(1, 5), direction=NORTH)
    seen, carrying = percepts(env)
    expected = (DATA / "appendix_a_prompt.txt").read_text(encoding="utf-8")
    observation = expected.split("Observation: ")[1].split("\n")[0]
    assert paper_observation(seen, carrying) == observation
    prompt = build_prompt(
        "go to a red ball after you pick up the grey key", {"percepts": seen, "carrying": None}, [], 0
    )
    assert prompt == expected.replace("Previous Steps:\n\n", "Previous Steps:\n\nStep: 1\n\n")


def test_compact_style():
    seen = [["wall", -2, -1], ["wall", 5, 0], ["wall", 1, 6], ["red ball", 4, 1], ["blue box", 0, 5]]
    assert compact_observation(seen, None) == (
        "Walls: 2 back, 5 forward, 1 left, 6 right. Objects: red ball 4 forward 1 right; blue box 5 right. "
        "Carrying: nothing."
    )
    assert compact_observation(
        [["wall", -1, 0], ["wall", 1, 0], ["wall", 0, -1], ["wall", 0, 1]], "red car"
    ) == ("Walls: 1 back, 1 forward, 1 left, 1 right. Objects: none. Carrying: red car.")


def test_minicity_display_names():
    objs = {(2, 1): Key("yellow"), (4, 3): Ball("red"), (5, 2): Box("purple")}
    env = scene(objs, agent=(1, 2), direction=EAST, carrying=Box("green"), cls=MiniCityLevel, size=(7, 5))
    seen, carrying = objects_only(env)
    assert seen == [["traffic cone", 1, -1], ["purple car", 4, 0], ["fire hydrant", 3, 1]]
    assert carrying == "green car"
    text = paper_observation(*percepts(env))
    assert "You see a fire hydrant 3 steps forward and 1 step right." in text
    assert not any(word in text for word in ("key", "ball", "box"))


def test_focus_puts_the_mission_objects_and_the_cell_in_front_first():
    from cofine.prompts.observation import focus_observation, mission_nouns

    percepts = [["wall", -2, 0], ["red ball", 4, 1], ["red ball", 1, 0], ["closed grey door", 3, -2], ["blue box", 2, 2]]
    text = focus_observation(percepts, None, "go to the grey door after you pick up a red ball")
    assert mission_nouns("go to the grey door after you pick up a red ball") == ["grey door", "red ball"]
    # mission order, nearest first among several matches, then the cell in front, then the compact text
    assert text.startswith(
        "Mission objects: closed grey door 3 forward 2 left; red ball 1 forward; red ball 4 forward 1 right. "
        "In front: red ball. Walls: 2 back,"
    )
    assert text.endswith("Carrying: nothing.")


def test_focus_says_carried_not_seen_and_empty():
    from cofine.prompts.observation import focus_observation

    text = focus_observation([["wall", 1, 0]], "green key", "put the green key next to the purple box")
    assert text.startswith("Mission objects: green key carried; purple box not seen. In front: wall.")
    city = focus_observation([["fire hydrant", 0, 2]], None, "go to the fire hydrant")
    assert city.startswith("Mission objects: fire hydrant 2 right. In front: empty.")
