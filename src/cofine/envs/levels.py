"""The scenario distributions D (``babyai``, paper §4.1) and D′ (``minicity``, paper §4.4).

Both are minigrid BabyAI levels (:class:`RoomGridLevel`): one room inside a one-cell wall, the agent at
a random pose, randomly drawn objects at random free cells, and one instruction from minigrid's
verifier language, so ``reset(seed=s)`` fully determines a scenario ξ and ``step`` reports success.

Mission families (paper §4.1 (c)), drawn uniformly when ``family`` is None:

- ``GoTo``            ``GoToInstr``                  "go to the red ball"
- ``PickUp``          ``PickupInstr``                "pick up a grey key"
- ``PickUpThenGoTo``  ``BeforeInstr`` / ``AfterInstr`` (chosen at random): "pick up the blue ball,
  then go to the red box" / "go to a red ball after you pick up the grey key"
- ``PutNext``         ``PutNextInstr``               "put the yellow ball next to the red key"

Objects are "the X" when only one object matches the description and "a X" otherwise (minigrid's rule).
"""

from __future__ import annotations

from minigrid.core.grid import Grid
from minigrid.core.roomgrid import Room, RoomGrid
from minigrid.core.world_object import Door, WorldObj
from minigrid.envs.babyai.core.roomgrid_level import RejectSampling, RoomGridLevel
from minigrid.envs.babyai.core.verifier import (
    AfterInstr,
    BeforeInstr,
    GoToInstr,
    ObjDesc,
    PickupInstr,
    PutNextInstr,
)

from cofine.envs.objects import COLORS, PLACEABLE, mission_noun

FAMILIES: tuple[str, ...] = ("GoTo", "PickUp", "PickUpThenGoTo", "PutNext")
_MAX_GEN_TRIES = 10_000


def check_family(family: str | None) -> str | None:
    if family is not None and family not in FAMILIES:
        raise ValueError(f"unknown mission family {family!r}; choose one of {', '.join(FAMILIES)}")
    return family


def article(noun: str) -> str:
    """English indefinite article for ``noun``."""
    return "an" if noun[:1] in "aeiou" else "a"


class DisplayObjDesc(ObjDesc):
    """A minigrid object description whose surface form uses the distribution's display names."""

    def __init__(self, obj_type: str, color: str, distribution: str):
        super().__init__(obj_type, color)
        self.distribution = distribution

    def surface(self, env) -> str:
        self.find_matching_objs(env)
        assert len(self.obj_set) > 0, "no object matching description"
        noun = mission_noun(self.type, self.color, self.distribution)
        return ("the " if len(self.obj_set) == 1 else article(noun) + " ") + noun


class BabyAILevel(RoomGridLevel):
    """D: an 8×8 grid (6×6 navigable), keys/balls/boxes of random colours, closed doors in the wall."""

    distribution = "babyai"
    num_objs_range: tuple[int, int] = (2, 8)  # inclusive, uniform
    num_doors_range: tuple[int, int] = (0, 2)  # inclusive, uniform

    def __init__(self, family: str | None = None, **kwargs):
        self.family = check_family(family)
        self.mission_family: str | None = None  # the family of the current scenario
        kwargs.setdefault("room_size", 8)
        super().__init__(num_rows=1, num_cols=1, **kwargs)

    # -- grid generation ------------------------------------------------------------------------
    def _gen_grid(self, width: int, height: int) -> None:
        """Rejection-sample a layout + instruction (RoomGridLevel's loop, without its prints)."""
        for _ in range(_MAX_GEN_TRIES):
            try:
                self._gen_room(width, height)
                self.gen_mission()
                self.validate_instrs(self.instrs)
            except (RejectSampling, RecursionError):
                continue
            break
        else:  # pragma: no cover - never observed
            raise RuntimeError(f"{type(self).__name__}: no valid scenario after {_MAX_GEN_TRIES} tries")
        self.surface = self.instrs.surface(self)
        self.mission = self.surface

    def _gen_room(self, width: int, height: int) -> None:
        RoomGrid._gen_grid(self, width, height)

    def step(self, action):
        # Doors sit in the outer wall and lead nowhere: never let the agent step onto the border
        # (minigrid would then look up cells outside the grid). Such a move is a no-op, like a wall.
        if action == self.actions.forward:
            fx, fy = self.front_pos
            if fx <= 0 or fy <= 0 or fx >= self.width - 1 or fy >= self.height - 1:
                action = self.actions.done
        return super().step(action)

    def _add_doors(self) -> list[WorldObj]:
        lo, hi = self.num_doors_range
        doors: list[WorldObj] = []
        for _ in range(self._rand_int(lo, hi + 1)):
            side = self._rand_int(0, 4)  # right, down, left, up
            if side in (0, 2):
                pos = (self.width - 1 if side == 0 else 0, self._rand_int(1, self.height - 1))
            else:
                pos = (self._rand_int(1, self.width - 1), self.height - 1 if side == 1 else 0)
            if self.grid.get(*pos).type == "door":
                continue
            door = Door(self._rand_elem(COLORS))
            self.put_obj(door, *pos)
            doors.append(door)
        return doors

    def _add_objects(self) -> list[WorldObj]:
        lo, hi = self.num_objs_range
        objs: list[WorldObj] = []
        for _ in range(self._rand_int(lo, hi + 1)):
            kind, color = self._rand_elem(PLACEABLE[self.distribution])
            obj, _ = self.add_object(0, 0, kind, color or self._rand_elem(COLORS))
            objs.append(obj)
        return objs

    # -- mission --------------------------------------------------------------------------------
    def gen_mission(self) -> None:
        doors = self._add_doors()
        self.place_agent(0, 0)
        objs = self._add_objects()
        self.check_objs_reachable()
        family = self.family or self._rand_elem(FAMILIES)
        self.mission_family = family
        self.instrs = self._make_instr(family, objs, objs + doors)

    def _desc(self, obj: WorldObj) -> DisplayObjDesc:
        return DisplayObjDesc(obj.type, obj.color, self.distribution)

    def _other(self, candidates: list[WorldObj], obj: WorldObj) -> WorldObj:
        """A random candidate that the description of ``obj`` does not also match."""
        others = [o for o in candidates if (o.type, o.color) != (obj.type, obj.color)]
        if not others:
            raise RejectSampling("no second object distinct from the first")
        return self._rand_elem(others)

    def _make_instr(self, family: str, objs: list[WorldObj], targets: list[WorldObj]):
        if family == "GoTo":
            return GoToInstr(self._desc(self._rand_elem(targets)))
        if family == "PickUp":
            return PickupInstr(self._desc(self._rand_elem(objs)))
        if family == "PickUpThenGoTo":
            a = self._rand_elem(objs)
            b = self._other(targets, a)
            pick, goto = PickupInstr(self._desc(a)), GoToInstr(self._desc(b))
            return BeforeInstr(pick, goto) if self._rand_bool() else AfterInstr(goto, pick)
        if family == "PutNext":
            a = self._rand_elem(objs)
            b = self._other(targets, a)
            return PutNextInstr(self._desc(a), self._desc(b))
        raise ValueError(family)


class MiniCityLevel(BabyAILevel):
    """D′: a 3×5 navigable grid (7 wide, 5 high with its wall) of traffic cones, fire hydrants, cars."""

    distribution = "minicity"
    num_objs_range = (2, 5)
    num_doors_range = (0, 0)
    grid_size: tuple[int, int] = (7, 5)  # (width, height) including the wall

    def __init__(self, family: str | None = None, **kwargs):
        super().__init__(family=family, **kwargs)
        self.width, self.height = self.grid_size

    def _gen_room(self, width: int, height: int) -> None:
        self.grid = Grid(width, height)
        self.grid.wall_rect(0, 0, width, height)
        self.room_grid = [[Room((0, 0), (width, height))]]
        self.agent_pos = (width // 2, height // 2)
        self.agent_dir = 0

    def room_from_pos(self, x: int, y: int) -> Room:
        return self.room_grid[0][0]
