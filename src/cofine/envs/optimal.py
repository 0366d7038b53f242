"""An exact optimal expert: the length d(s) of a shortest plan from a state, the optimal set O(t), a plan.

For a state s of a live BabyAI/minicity env, :func:`optimal_set` returns d(s), the fewest actions (of the six
options) after which ``env.step`` reports success, and O(s), every first action of such a shortest plan.
:func:`optimal_plan` follows O(t) from ``reset(seed)`` to success, breaking ties in the fixed order
:data:`TIE_ORDER` (go forward, turn left, turn right, pick up, drop, toggle): the optimal expert.

How (exact, not a heuristic planner):

- **Breadth-first search over env states.** Every transition runs the level's own ``step`` (BabyAILevel →
  RoomGridLevel → MiniGridEnv: movement, pick-up, drop, toggle, the verifier); only the observation
  (``gen_obs``, a pure function of the state that no transition reads) is skipped while searching, which
  makes a step ~30× cheaper. The state is restored in place before each transition, only in the parts
  that differ from the state the level is in; a turn or a step forward re-reads only the pose and the
  verifier's flags, and a drop updates the descriptions from the state key instead of a scan of the grid.
- **A complete state key** (:class:`StateCodec`): agent position and direction, the carried object, where
  every object is (cell, carried or gone: a toggled box disappears), every door's open/locked flags, and the
  verifier's whole state: per instruction node its progress flags (``a_done``/``b_done``, ``preCarrying``,
  ``lastStepMatch``) and its descriptions' tracked objects and positions (``obj_set``/``obj_poss``, which a
  drop recomputes). An attribute of minigrid's verifier that the codec does not know is an error, so the
  key cannot silently miss state. Objects are identified by their index, so two red balls stay distinct.
  ``step_count`` is not state: it only scales the reward's size and truncates at ``max_steps``, and is held
  at 0 while searching.
- **Pruning by an admissible lower bound** h(s) ≤ d(s) (:func:`lower_bound`, proofs in its docstrings): a
  search at bound B does not expand a state reached after g actions with g + h > B. The bounds use exact
  shortest pose distances on the room without obstacles, which no real move sequence can beat. B starts at
  max(a known lower bound, h(s)) and rises to the least pruned g + h until a search succeeds, so the first
  success is at B = d(s); B never passes U, an upper bound (the remaining length of a plan known to work).
- **O(s) and a cache**: each search keeps its layered graph with every edge into each layer; a pass back from
  the successful transitions marks the states on a shortest plan and caches d and O for each (the shortest
  plans from such a state are exactly the suffixes of those from s). Along a plan that keeps to optimal
  actions, one search answers every later step (:class:`OptimalExpert`).

Tested against an unpruned reference search on sampled states and against BabyAIBot (tests/envs/).
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass
from functools import lru_cache
from typing import Any

import numpy as np
from minigrid.envs.babyai.core.verifier import (
    AfterInstr,
    BeforeInstr,
    GoToInstr,
    ObjDesc,
    PickupInstr,
    PutNextInstr,
)

from cofine.actions import NUM_ACTIONS
from cofine.errors import CofineError

# Tie-break order of the optimal expert among the actions of O(t): go forward first (the bot's habit when a
# step forward and a turn tie), then turn left, turn right, pick up, drop, toggle.
TIE_ORDER: tuple[int, ...] = (2, 0, 1, 3, 4, 5)
_DIRS = ((1, 0), (0, 1), (-1, 0), (0, -1))  # minigrid's DIR_TO_VEC: right, down, left, up
INF = 10**6
_MOVES = (0, 1, 2)  # turn left, turn right, go forward: only the pose and the verifier's flags change


# Attributes of minigrid's verifier objects that the state key covers (any other is an error).
_INSTR_LINKS = ("env", "desc", "desc_move", "desc_fixed", "instr_a", "instr_b", "strict")
_INSTR_STATE = ("a_done", "b_done", "lastStepMatch", "preCarrying")
_DESC_STATIC = ("type", "color", "loc", "distribution")  # distribution: cofine's display names
_DESC_STATE = ("obj_set", "obj_poss")


class SearchError(CofineError):
    """The search found no plan within its bound (the bound was not an upper bound, or none exists)."""

    def __init__(self, message: str, expanded: int = 0):
        super().__init__(message)
        self.expanded = expanded


@dataclass(frozen=True)
class OptimalSet:
    """d(s) (``length``) and O(s) (``actions``, ascending action ids) of one state."""

    length: int
    actions: tuple[int, ...]
    expanded: int  # states expanded by the search (its cost)


# -- exact pose distances on the open room ----------------------------------------------------------------
@lru_cache(maxsize=8)
def pose_tables(width: int, height: int) -> tuple[np.ndarray, np.ndarray]:
    """``(D, FT)`` for a ``width`` × ``height`` grid whose border the agent never enters.

    Pose id = (y * width + x) * 4 + dir. ``D[p, q]``: fewest actions (turns, steps forward) from pose p to
    pose q with no obstacle inside the border (INF where q is not reachable, e.g. on the border).
    ``FT[c, p]``: fewest actions from pose p to a pose that faces cell c (front cell = c). Obstacles,
    doors and objects only lengthen real paths (a forward into one is a wasted action), so both are lower
    bounds of the real ones.
    """
    n = width * height * 4

    def inside(x: int, y: int) -> bool:
        return 0 < x < width - 1 and 0 < y < height - 1

    def succ(p: int) -> list[int]:
        cell, d = divmod(p, 4)
        y, x = divmod(cell, width)
        out = [cell * 4 + (d + 1) % 4, cell * 4 + (d + 3) % 4]
        nx, ny = x + _DIRS[d][0], y + _DIRS[d][1]
        if inside(nx, ny):
            out.append((ny * width + nx) * 4 + d)
        return out

    dist = np.full((n, n), INF, dtype=np.int64)
    for src in range(n):
        y, x = divmod(src // 4, width)
        if not inside(x, y):
            continue
        row = dist[src]
        row[src] = 0
        queue = deque([src])
        while queue:
            p = queue.popleft()
            for q in succ(p):
                if row[q] == INF:
                    row[q] = row[p] + 1
                    queue.append(q)
    face = np.full((width * height, n), INF, dtype=np.int64)
    for cy in range(height):
        for cx in range(width):
            goals = [((cy - dy) * width + (cx - dx)) * 4 + d for d, (dx, dy) in enumerate(_DIRS)
                     if inside(cx - dx, cy - dy)]
            if goals:
                face[cy * width + cx] = dist[:, goals].min(axis=1)
    return dist, face


# -- the state codec --------------------------------------------------------------------------------------
class StateCodec:
    """Snapshots (hashable, complete) and in-place restores of one live level ``u`` (``env.unwrapped``).

    Built on the state to search from: it lists the level's objects (everything on the grid but walls, and
    the carried object) and the verifier's instruction nodes and descriptions.
    """

    def __init__(self, u: Any):
        self.u = u
        grid = u.grid
        self.width = grid.width
        objs = [c for c in grid.grid if c is not None and c.type != "wall"]
        if u.carrying is not None:
            objs.append(u.carrying)
        self.objs = objs
        self.index = {id(o): i for i, o in enumerate(objs)}
        self.doors = [i for i, o in enumerate(objs) if o.type == "door"]
        self.nodes: list[Any] = []
        self.descs: list[ObjDesc] = []
        self._walk(u.instrs)
        self.node_keys = [(n, tuple(k for k in _INSTR_STATE if hasattr(n, k))) for n in self.nodes]
        self._desc_seen: list[tuple | None] = [None] * len(self.descs)  # (obj_set, obj_poss, their key part)
        for o in objs:  # every object's cur_pos names its cell (minigrid sets it when it places one)
            if o is not u.carrying and o.cur_pos is not None and grid.get(*o.cur_pos) is not o:
                raise CofineError(f"object {o.type} at {o.cur_pos} is not in its cell; the optimal expert needs "
                                  "every object's cur_pos to be where the grid holds it")

    def _walk(self, instr: Any) -> None:
        unknown = [k for k in vars(instr) if k not in _INSTR_LINKS + _INSTR_STATE]
        if unknown:
            raise CofineError(f"verifier node {type(instr).__name__} has state {unknown} that the optimal "
                              "expert's state key does not cover; extend cofine.envs.optimal.StateCodec")
        self.nodes.append(instr)
        for key in ("desc", "desc_move", "desc_fixed"):
            desc = getattr(instr, key, None)
            if desc is not None:
                extra = [k for k in vars(desc) if k not in _DESC_STATIC + _DESC_STATE]
                if extra:
                    raise CofineError(f"object description has state {extra} that the optimal expert's state "
                                      "key does not cover; extend cofine.envs.optimal.StateCodec")
                self.descs.append(desc)
        for key in ("instr_a", "instr_b"):
            child = getattr(instr, key, None)
            if child is not None:
                self._walk(child)

    def _ref(self, obj: Any) -> int:
        return -1 if obj is None else self.index[id(obj)]

    def _cell(self, obj: Any) -> int:
        """Where ``obj`` is: its cell index, -1 carried, -2 gone (a toggled box leaves the grid)."""
        u = self.u
        if u.carrying is obj:
            return -1
        pos = obj.cur_pos
        if pos is None or pos[0] < 0:
            return -2
        c = int(pos[1]) * self.width + int(pos[0])
        return c if u.grid.grid[c] is obj else -2

    def snapshot(self) -> tuple:
        """The complete state as a hashable tuple (also what :meth:`restore` reads)."""
        u = self.u
        carrying, cells, width = u.carrying, u.grid.grid, self.width
        where = []
        for obj in self.objs:  # as _cell, inlined: this runs once per search transition
            if obj is carrying:
                where.append(-1)
                continue
            pos = obj.cur_pos
            if pos is None or pos[0] < 0:
                where.append(-2)
                continue
            c = int(pos[1]) * width + int(pos[0])
            where.append(c if cells[c] is obj else -2)
        objs = self.objs
        doors = tuple((objs[i].is_open, objs[i].is_locked) for i in self.doors)
        nodes = tuple(tuple(self._value(getattr(n, k)) for k in keys) for n, keys in self.node_keys)
        ref = self._ref
        descs = []
        for i, d in enumerate(self.descs):  # minigrid replaces these lists, never edits them: cache by identity
            seen = self._desc_seen[i]
            if seen is None or seen[0] is not d.obj_set or seen[1] is not d.obj_poss:
                value = (tuple(ref(o) for o in d.obj_set), tuple((int(p[0]), int(p[1])) for p in d.obj_poss))
                seen = self._desc_seen[i] = (d.obj_set, d.obj_poss, value)
            descs.append(seen[2])
        descs = tuple(descs)
        pos = u.agent_pos
        return (int(pos[0]), int(pos[1]), int(u.agent_dir), ref(carrying), tuple(where), doors, nodes, descs)

    def after_move(self, s: tuple) -> tuple:
        """The snapshot after a turn or a step forward from snapshot ``s``: :meth:`snapshot`'s value, read in
        part. Such an action changes the agent's pose and, through ``verify``, the instruction nodes' flags;
        no object, door or description changes (minigrid moves objects only on pick-up, drop and toggle,
        and updates descriptions only on a drop), so those parts are ``s``'s own."""
        u = self.u
        nodes = tuple(tuple(self._value(getattr(n, k)) for k in keys) for n, keys in self.node_keys)
        pos = u.agent_pos
        return (int(pos[0]), int(pos[1]), int(u.agent_dir), s[3], s[4], s[5], nodes, s[7])

    def _value(self, v: Any) -> Any:
        if v is None or isinstance(v, (bool, str, int)):
            return v
        return ("obj", self._ref(v))

    def _unvalue(self, v: Any) -> Any:
        if isinstance(v, tuple):
            return None if v[1] < 0 else self.objs[v[1]]
        return v

    def restore(self, s: tuple, current: tuple | None = None) -> None:
        """Put the level back into snapshot ``s`` (in place: the verifier keeps referring to the same objects).
        ``current``: the snapshot the level is in now, if known; then only the parts that differ are set."""
        u = self.u
        x, y, d, carrying, where, doors, nodes, descs = s
        if current is None or current[4] != where:
            cells = u.grid.grid
            for obj in self.objs:  # lift every object off the grid, then place each where s has it
                c = self._cell(obj)
                if c >= 0:
                    cells[c] = None
            width = self.width
            for obj, c in zip(self.objs, where, strict=True):
                if c >= 0:
                    cells[c] = obj
                    obj.cur_pos = (c % width, c // width)
                else:
                    obj.cur_pos = (-1, -1)
        if current is None or current[5] != doors:
            for i, (is_open, is_locked) in zip(self.doors, doors, strict=True):
                self.objs[i].is_open, self.objs[i].is_locked = is_open, is_locked
        if current is None or current[6] != nodes:
            for (n, keys), vals in zip(self.node_keys, nodes, strict=True):
                for k, v in zip(keys, vals, strict=True):
                    setattr(n, k, self._unvalue(v))
        if current is None or current[7] != descs:
            for desc, (objs, poss) in zip(self.descs, descs, strict=True):
                desc.obj_set = [self.objs[i] for i in objs]
                desc.obj_poss = list(poss)
        u.agent_pos = (x, y)
        u.agent_dir = d
        u.carrying = None if carrying < 0 else self.objs[carrying]


# -- the admissible lower bound ---------------------------------------------------------------------------
class _Bound:
    """What the bounds of one state read: the pose, where the objects are, the open-room pose tables."""

    def __init__(self, codec: StateCodec, s: tuple):
        x, y, d, self.carrying, self.where = s[0], s[1], s[2], s[3], s[4]
        self.codec = codec
        self.width, self.height = codec.u.grid.width, codec.u.grid.height
        self.dist, self.face = pose_tables(self.width, self.height)
        self.pose = (y * self.width + x) * 4 + d

    def tracked(self, desc: ObjDesc) -> list[int]:
        index = self.codec.index
        return [index[id(o)] for o in desc.obj_set]

    def cells(self, objs: list[int]) -> list[int]:
        return [self.where[i] for i in objs if self.where[i] >= 0]

    def to_face(self, cells: list[int]) -> int:
        """F: the fewest actions from the current pose to face one of ``cells`` (INF for none)."""
        return int(self.face[cells, self.pose].min()) if cells else INF

    def via(self, cells: list[int], then: np.ndarray) -> int:
        """min over poses P facing one of ``cells`` of D(pose, P) + then[P]: reach P, then go on."""
        poses = [p for c in cells for p in _facing(self.width, self.height)[c]]
        return int((self.dist[self.pose, poses] + then[poses]).min()) if poses else INF

    def next_to(self, cells: list[int]) -> list[int]:
        w, h = self.width, self.height
        return sorted({(c // w + dy) * w + c % w + dx for c in cells for dx, dy in _DIRS
                       if 0 <= c % w + dx < w and 0 <= c // w + dy < h})

    def movable(self, objs: list[int]) -> list[int]:
        """Cells of those of ``objs`` on the grid that can be picked up (not doors)."""
        return [self.where[i] for i in objs if self.where[i] >= 0 and self.codec.objs[i].type != "door"]


@lru_cache(maxsize=8)
def _facing(width: int, height: int) -> tuple[tuple[int, ...], ...]:
    """Per cell, the poses inside the room whose front cell it is."""
    out = []
    for c in range(width * height):
        cx, cy = c % width, c // width
        out.append(tuple(((cy - dy) * width + cx - dx) * 4 + d for d, (dx, dy) in enumerate(_DIRS)
                         if 0 < cx - dx < width - 1 and 0 < cy - dy < height - 1))
    return tuple(out)


def _active(instr: Any) -> tuple[Any, Any]:
    """The sub-instruction being verified now and the one that follows it (None if none)."""
    if isinstance(instr, BeforeInstr):
        if instr.a_done == "success":
            return _active(instr.instr_b)[0], None
        return _active(instr.instr_a)[0], instr.instr_b
    if isinstance(instr, AfterInstr):
        if instr.b_done == "success":
            return _active(instr.instr_a)[0], None
        return _active(instr.instr_b)[0], instr.instr_a
    return instr, None


def lower_bound(codec: StateCodec, s: tuple) -> int:
    """h(s) ≤ d(s) for a state that has not succeeded, so h ≥ 1; INF where no plan exists.

    Facts the bounds rest on (minigrid's verifier): a description's tracked objects (``obj_set``) are fixed
    at reset; a tracked object on the grid always stands at a cell listed in ``obj_poss``, which only a drop
    recomputes (to the tracked objects' cells); an object moves only by a pick-up (hands empty, facing it)
    and a later drop; F(c), the open-room distance to face cell c, is at most the real one; and a plan that
    faces X, then Y, costs at least D(pose, P) + D(P, Y) for the pose P where it faced X (triangle
    inequality). Each bound is the minimum over the ways a plan can go, each way bounded from below.
    """
    b = _Bound(codec, s)
    active, after = _active(codec.u.instrs)
    if isinstance(active, GoToInstr):
        return _goto_bound(b, active)
    if isinstance(active, PickupInstr):
        alone = _pickup_bound(b, active)
        if isinstance(after, GoToInstr):
            return max(alone, _pick_then_goto_bound(b, active, after))
        return alone
    if isinstance(active, PutNextInstr):
        return _putnext_bound(b, active)
    return 1  # an instruction these bounds do not know: the trivial bound (not yet succeeded)


def _goto_bound(b: _Bound, goto: GoToInstr) -> int:
    """Success: after an action, the front cell is in obj_poss. Carrying a tracked object, one drop does it
    (the drop recomputes obj_poss). Otherwise obj_poss changes only when a tracked object is dropped, which
    must first be picked up while facing it, i.e. facing a cell of obj_poss: face one."""
    if b.carrying in b.tracked(goto.desc):
        return 1
    return max(1, b.to_face([py * b.width + px for px, py in goto.desc.obj_poss]))


def _pickup_bound(b: _Bound, pick: PickupInstr) -> int:
    """Success: a pick-up with empty hands before and a tracked object after. Face a tracked object on the
    grid and pick it up (+1), with a drop first if the hands are full (+1, the pose stays); carrying a
    tracked one: drop it and pick it up again (2)."""
    tracked = b.tracked(pick.desc)
    if b.carrying in tracked:
        return 2
    return b.to_face(b.cells(tracked)) + 1 + (b.carrying >= 0)


def _pick_then_goto_bound(b: _Bound, pick: PickupInstr, goto: GoToInstr) -> int:
    """A pick-up, then a go-to (checked from the action that completes the pick-up on). If no go-to object
    moves, the go-to cells stay those of obj_poss or fewer: face a pick-up object at a pose P, pick it up,
    then face a go-to cell from P. Moving a go-to object first costs: face it, pick it up, drop it, pick up
    the pick-up object (≥ 3 + F)."""
    tracked, goal = b.tracked(pick.desc), b.tracked(goto.desc)
    if b.carrying in goal or set(tracked) & set(goal):
        return 1  # the alone bound (taken by the caller) covers it
    goto_cells = [py * b.width + px for px, py in goto.desc.obj_poss]
    if not goto_cells:
        return INF if not b.movable(goal) and b.carrying not in goal else 1
    then = b.face[goto_cells].min(axis=0)  # (poses,) fewest actions from a pose to face a go-to cell
    if b.carrying in tracked:  # drop it and pick it up again from some pose, then face a go-to cell
        tight = 2 + int(then[b.pose])
    else:
        tight = b.via(b.cells(tracked), then + 1) + (b.carrying >= 0)
    movable, targets = b.movable(goal), b.cells(tracked)
    if not movable or not targets:
        return tight
    # Moving a go-to object first: face it (at P), pick it up, drop it, later face a pick-up object, pick it
    # up, and at least one more action (the front cell is then empty, so no go-to object is there).
    escape = b.via(movable, b.face[targets].min(axis=0)) + 4
    return min(tight, escape)


def _putnext_bound(b: _Bound, put: PutNextInstr) -> int:
    """Success: dropping a tracked moving object (carried before the drop) on a cell next to a tracked fixed
    object on the grid (the drop recomputes obj_poss). If no fixed object moves: carrying a mover, face a
    cell next to a fixed object and drop (+1); with empty hands, face a mover at a pose P, pick it up, face
    such a cell from P, drop; holding something else, drop it first (+1). Moving a fixed object costs: face
    it, pick it up, drop it, pick up the mover, drop it (≥ 4 + F; one more if the hands must be emptied)."""
    movers, fixed = b.tracked(put.desc_move), b.tracked(put.desc_fixed)
    targets = b.next_to(b.cells(fixed))
    movable, mover_cells = b.movable(fixed), b.cells(movers)
    f_fixed = b.to_face(movable) if movable else INF
    if movable and mover_cells and b.carrying not in movers:  # the plan faces a fixed object and a mover
        f_fixed = max(f_fixed, min(b.via(movable, b.face[mover_cells].min(axis=0)),
                                   b.via(mover_cells, b.face[movable].min(axis=0))))
    if b.carrying in movers:
        return min(b.to_face(targets) + 1, 5 + f_fixed)
    if b.carrying in fixed:  # a fixed object is moving already: drop it, face a mover, pick it up, drop it
        return 3 + b.to_face(b.cells(movers))
    if targets:
        then = b.face[targets].min(axis=0) + 2  # pick up, (walk to face a target), drop
        tight = b.via(b.cells(movers), then)
    else:
        tight = INF
    if b.carrying >= 0:
        return min(1 + tight, 5 + f_fixed)
    return min(tight, 4 + f_fixed)


# -- the search -------------------------------------------------------------------------------------------
class _LeanSteps:
    """Within the block, ``env.step`` skips work that no transition reads. ``u.gen_obs`` returns None (an
    instance attribute shadows the method): the observation is the agent's view, a pure function of the
    state. And, given ``codec``, a drop's ``u.update_objs_poss`` reads the tracked objects' cells from
    ``codec`` instead of scanning the grid (:func:`tracked_positions`, the same lists as minigrid's)."""

    def __init__(self, u: Any, codec: StateCodec | None = None):
        self.u, self.codec = u, codec

    def __enter__(self) -> None:
        self.u.gen_obs = lambda *a, **k: None
        if self.codec is not None:
            self.u.update_objs_poss = lambda instr=None: tracked_positions(self.codec)

    def __exit__(self, *exc: object) -> None:
        del self.u.gen_obs
        if self.codec is not None:
            del self.u.update_objs_poss


def tracked_positions(codec: StateCodec) -> None:
    """What minigrid's ``update_objs_poss`` does after a drop, without its scan of every cell: each object
    description keeps tracking the same objects (``find_matching_objs(use_location=False)``) and lists
    the cells of those still on the grid, in the scan's order (x, then y), as a new ``obj_poss`` list."""
    width = codec.width
    for desc in codec.descs:
        cells = [codec._cell(o) for o in desc.obj_set
                 if (desc.type is None or o.type == desc.type) and (desc.color is None or o.color == desc.color)]
        desc.obj_poss = sorted((c % width, c // width) for c in cells if c >= 0)


class OptimalExpert:
    """The optimal expert of one scenario: build it on the live env right after ``reset(seed)``, then ask
    :meth:`optimal_set` for the env's current state at any step (the env is left as it was).

    Every search keeps the layered graph of the states it reached; once a search from s finds d(s), a pass
    back from the successful transitions marks the states that lie on a shortest plan from s, and caches
    for each its distance and optimal set (a state at depth g of such a plan has d = d(s) − g, and its
    shortest plans are exactly the suffixes: any shorter one would shorten d(s)). So along a plan that
    keeps to optimal actions, one search answers every later step; a suboptimal action leads to a state
    that is searched anew.
    """

    def __init__(self, env: Any, prune: bool = True):
        self.u = env.unwrapped
        self.codec = StateCodec(self.u)
        self.prune = prune
        self.cache: dict[tuple, tuple[int, int]] = {}  # state -> (d, bitmask of O)
        self.transitions: dict[tuple, list] = {}  # state -> its six successors
        self.bounds: dict[tuple, int] = {}  # state -> h
        self.expanded = 0  # states expanded by all searches so far (the cost)
        self.searches = 0
        self.now: tuple | None = None  # the snapshot the level is in while searching (None: unknown)

    def optimal_set(self, upper: int = 64, lower: int = 1) -> OptimalSet:
        """d(s) and O(s) of the env's current state s. ``upper``: a bound U ≥ d(s) (e.g. the remaining
        length of a plan known to succeed); ``lower``: one ≤ d(s) (e.g. d of the previous state − 1).
        With pruning the search runs at bound B = max(lower, h(s)), B + 1, ... up to U and stops at the
        first B that holds a plan: a search at bound B prunes every state with g + h > B, so it is cheap
        while B is tight, and the first B that succeeds is d(s) (each smaller one found no plan of B
        actions). ``prune=False`` (the reference the tests compare against) searches once, to U, without
        the lower bound. Raises :class:`SearchError` if no plan of at most ``upper`` actions exists."""
        codec, u = self.codec, self.u
        root = self.now = codec.snapshot()
        hit = self.cache.get(root)
        if hit is not None:
            return OptimalSet(hit[0], _bits(hit[1]), 0)
        step_count = u.step_count
        before = self.expanded
        try:
            with _LeanSteps(u, codec):
                bound = max(lower, self._h(root)) if self.prune else upper
                while bound <= upper:
                    skip = self._search(root, bound)
                    if skip == 0:
                        d, mask = self.cache[root]
                        return OptimalSet(d, _bits(mask), self.expanded - before)
                    bound = skip  # every bound below the least pruned g + h searches the same states
        finally:
            codec.restore(root)  # all of it: robust to whatever interrupted the search
            self.now = None  # the caller steps the level next
            u.step_count = step_count
        raise SearchError(f"no plan of at most {upper} actions from this state (mission {u.mission!r})",
                          self.expanded - before)

    def _search(self, root: tuple, bound: int) -> int:
        """Breadth-first search from ``root`` to depth ``bound``; on success, cache every state on a
        shortest plan and return 0; else the next bound worth a search: the least g + h of a pruned state
        (every bound below it expands the same states and fails again), at least ``bound`` + 1."""
        prune = self.prune
        self.searches += 1
        seen = {root}
        layers: list[list[tuple]] = [[root]]
        parents: list[dict[tuple, list[tuple[tuple, int]]]] = [{}]  # per layer: state -> [(parent, action)]
        goals: dict[tuple, int] = {}  # state of the last layer -> bitmask of its successful actions
        least = INF  # the least g + h of a pruned state
        for g in range(bound):
            nxt: dict[tuple, list[tuple[tuple, int]]] = {}
            for state in layers[g]:
                self.expanded += 1
                for a, child in enumerate(self._children(state)):
                    if child is _SUCCESS:
                        goals[state] = goals.get(state, 0) | 1 << a
                        continue
                    if child is _FAILURE or child in seen:
                        continue  # a failed mission is a dead end
                    edges = nxt.get(child)
                    if edges is not None:
                        edges.append((state, a))
                        continue
                    f = g + 1 + self._h(child) if prune else 0
                    if f > bound:
                        seen.add(child)  # h reads the state only, and g + 1 is its fewest actions
                        least = min(least, f)
                        continue
                    nxt[child] = [(state, a)]
            if goals:
                self._mark(layers, parents, goals, g)
                return 0
            if not nxt:
                break
            seen.update(nxt)
            layers.append(list(nxt))
            parents.append(nxt)
        return max(bound + 1, least)

    def _children(self, state: tuple) -> list:
        """The six successors of ``state`` through the level's ``step`` (_SUCCESS / _FAILURE where the
        episode ends), remembered: a search at the next bound, or from a later state, reuses them."""
        out = self.transitions.get(state)
        if out is None:
            codec, u = self.codec, self.u
            out = []
            now = self.now  # the snapshot the level is in (None: unknown, restore it all)
            for a in range(NUM_ACTIONS):
                codec.restore(state, now)
                u.step_count = 0  # never truncated while searching
                _, reward, terminated, _, _ = u.step(a)
                now = None if terminated else codec.after_move(state) if a in _MOVES else codec.snapshot()
                out.append((_SUCCESS if reward > 0 else _FAILURE) if terminated else now)
            self.transitions[state] = out
            self.now = now
        return out

    def _h(self, state: tuple) -> int:
        h = self.bounds.get(state)
        if h is None:
            self.codec.restore(state, self.now)
            self.now = state
            h = self.bounds[state] = lower_bound(self.codec, state)
        return h

    def _mark(self, layers: list, parents: list, goals: dict[tuple, int], last: int) -> None:
        """Cache (d, O) of every state on a shortest plan, walking back from the successful layer."""
        masks = dict(goals)  # states on a shortest plan in layer g -> bitmask of their optimal actions
        for g in range(last, -1, -1):
            for state, mask in masks.items():
                self.cache[state] = (last + 1 - g, mask)
            if g == 0:
                break
            up: dict[tuple, int] = {}
            for state in masks:
                for parent, a in parents[g][state]:
                    up[parent] = up.get(parent, 0) | 1 << a
            masks = up


_SUCCESS, _FAILURE = ("success",), ("failure",)  # successors that end the episode (no state tuple is these)


def _bits(mask: int) -> tuple[int, ...]:
    return tuple(a for a in range(NUM_ACTIONS) if mask >> a & 1)


def optimal_set(env: Any, upper: int = 64, lower: int = 1, prune: bool = True) -> OptimalSet:
    """d(s) and O(s) of a live env's current state, with a fresh :class:`OptimalExpert` (no cache)."""
    return OptimalExpert(env, prune=prune).optimal_set(upper, lower)


def first_choice(actions: tuple[int, ...]) -> int:
    """The optimal expert's action among O(t): the first of :data:`TIE_ORDER` in it."""
    return next(a for a in TIE_ORDER if a in actions)


def optimal_plan(env: Any, upper: int = 64) -> tuple[list[int], list[OptimalSet]]:
    """From the current state of a live env (e.g. just after ``reset(seed)``), the optimal expert's plan
    (ties broken by :data:`TIE_ORDER`) and the optimal set at each of its steps; the env is stepped to the
    end (success). ``upper`` ≥ d(s0), e.g. the bot's plan length."""
    u = env.unwrapped
    expert = OptimalExpert(u)
    actions: list[int] = []
    sets: list[OptimalSet] = []
    bound, low = upper, 1
    while True:
        o = expert.optimal_set(bound, low)
        a = first_choice(o.actions)
        sets.append(o)
        actions.append(a)
        with _LeanSteps(u):  # the plan's own steps need no observation either
            _, reward, terminated, _, _ = u.step(a)
        if terminated:
            if reward > 0 and o.length == 1:
                return actions, sets
            raise SearchError(f"the optimal plan ended after {len(actions)} actions without the success the "
                              f"search promised (mission {u.mission!r})")
        bound = low = o.length - 1  # d(s') = d(s) − 1 after an optimal action: an exact bound


def label_plan(env: Any, actions: list[int]) -> list[OptimalSet]:
    """O(t) and d(s_t) at every step of a plan known to succeed (e.g. the bot's), from the live env's
    current state (e.g. just after ``reset(seed)``); the env is stepped through the plan."""
    u = env.unwrapped
    expert = OptimalExpert(u)
    out: list[OptimalSet] = []
    low = 1
    for t, a in enumerate(actions):
        o = expert.optimal_set(len(actions) - t, low)
        out.append(o)
        # d(s') = d(s) − 1 after an optimal action; after any other, 1 + d(s') > d(s), so d(s') ≥ d(s)
        low = max(1, o.length - 1) if a in o.actions else o.length
        with _LeanSteps(u):  # the plan's own steps need no observation either
            u.step(a)
    return out
