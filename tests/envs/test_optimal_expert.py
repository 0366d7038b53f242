"""The exact optimal expert (cofine.envs.optimal): against unpruned and independent reference searches on
sampled states, against BabyAIBot, and its state codec against deep copies of the env."""

from __future__ import annotations

import copy
import random

import gymnasium
import numpy as np
import pytest

import cofine.envs  # noqa: F401  (registers the ids)
from cofine.envs.expert import PlanRejected, solve
from cofine.envs.levels import FAMILIES
from cofine.envs.optimal import (
    TIE_ORDER,
    OptimalExpert,
    StateCodec,
    first_choice,
    label_plan,
    lower_bound,
    optimal_plan,
    optimal_set,
    pose_tables,
    tracked_positions,
)
from cofine.envs.registry import env_id


def _scenarios(distribution: str, family: str, count: int, start: int = 0) -> list[tuple[str, int, list[int]]]:
    """(env id, seed, bot plan) of the first ``count`` seeds from ``start`` that the bot solves."""
    eid, out, seed = env_id(distribution, family), [], start
    while len(out) < count:
        try:
            out.append((eid, seed, solve(eid, seed)[0]))
        except PlanRejected:
            pass
        seed += 1
    return out


def _at(eid: str, seed: int, prefix: list[int]):
    env = gymnasium.make(eid)
    env.reset(seed=seed)
    for a in prefix:
        env.step(a)
    return env


def _reference(env, depth: int) -> tuple[int, tuple[int, ...]]:
    """An independent breadth-first search: deep copies of the whole env stepped through gymnasium (with
    observations), states keyed by minigrid's own grid encoding, the carried object and the verifier's
    attributes; no bound but ``depth``. Returns (d, O)."""
    def key(e) -> tuple:
        u = e.unwrapped

        def enc(v):
            if hasattr(v, "encode") and hasattr(v, "type"):
                return ("obj", v.type, v.color)
            if isinstance(v, (list, tuple)):
                return tuple(enc(x) for x in v)
            if isinstance(v, np.ndarray):
                return tuple(v.tolist())
            return v

        nodes, stack = [], [u.instrs]
        while stack:
            n = stack.pop()
            state = []
            for k, v in sorted(vars(n).items()):
                if k in ("env", "instr_a", "instr_b"):
                    continue
                if k.startswith("desc"):
                    state.append((k, enc(v.obj_set), enc(v.obj_poss)))
                else:
                    state.append((k, enc(v)))
            nodes.append(tuple(state))
            stack += [getattr(n, k) for k in ("instr_a", "instr_b") if hasattr(n, k)]
        carrying = None if u.carrying is None else (u.carrying.type, u.carrying.color)
        return (tuple(int(x) for x in u.agent_pos), int(u.agent_dir), u.grid.encode().tobytes(), carrying,
                tuple(nodes))

    env.unwrapped.step_count = 0
    layer: dict = {key(env): (env, frozenset())}
    seen = set(layer)
    for g in range(depth):
        nxt: dict = {}
        found: set[int] = set()
        for e, firsts in layer.values():
            for a in range(6):
                c = copy.deepcopy(e)
                c.unwrapped.step_count = 0
                _, reward, terminated, _, _ = c.step(a)
                f = {a} if g == 0 else firsts
                if terminated:
                    if reward > 0:
                        found |= f
                    continue
                k = key(c)
                if k in nxt:  # reached again at this depth: through these first actions too
                    nxt[k] = (nxt[k][0], nxt[k][1] | f)
                elif k not in seen:
                    nxt[k] = (c, frozenset(f))
        if found:
            return g + 1, tuple(sorted(found))
        seen |= set(nxt)
        layer = nxt
    raise AssertionError("no plan within depth")


@pytest.mark.parametrize("distribution", ["babyai", "minicity"])
def test_pruned_search_matches_the_unpruned_one_on_sampled_states(distribution: str) -> None:
    """d(s) and O(s) with the lower bound, the iterative bounds and the plan cache equal those of a plain
    breadth-first search to the bot's remaining length (same env steps, no pruning)."""
    rng = random.Random(7)
    checked = 0
    for family in FAMILIES:
        for eid, seed, plan in _scenarios(distribution, family, 3, start=40):
            for t in sorted(rng.sample(range(len(plan)), min(3, len(plan)))):
                if len(plan) - t > 8:  # the unpruned search grows fast with the depth
                    continue
                env = _at(eid, seed, plan[:t])
                ref = optimal_set(env, upper=len(plan) - t, prune=False)
                got = OptimalExpert(env).optimal_set(upper=len(plan) - t)
                assert (got.length, got.actions) == (ref.length, ref.actions), (eid, seed, t)
                assert got.expanded <= ref.expanded
                checked += 1
    assert checked >= 12


def test_search_matches_an_independent_deepcopy_search_near_the_goal() -> None:
    """Up to three actions from success, d and O equal those of a search that shares no code with it."""
    checked = 0
    for family in FAMILIES:
        for eid, seed, plan in _scenarios("babyai", family, 2, start=80):
            for left in (1, 2, 3):
                if left > len(plan):
                    continue
                env = _at(eid, seed, plan[: len(plan) - left])
                want = _reference(env, left)
                got = optimal_set(env, upper=left)
                assert (got.length, got.actions) == want, (eid, seed, left)
                checked += 1
    assert checked >= 20


@pytest.mark.parametrize("distribution", ["babyai", "minicity"])
def test_the_optimal_plan_is_never_longer_than_the_bot_and_equal_where_the_bot_is_optimal(distribution: str) -> None:
    longer = 0
    for family in FAMILIES:
        for eid, seed, bot in _scenarios(distribution, family, 6):
            env = gymnasium.make(eid)
            env.reset(seed=seed)
            sets = label_plan(env, bot)
            env.reset(seed=seed)
            plan, psets = optimal_plan(env, upper=len(bot))
            assert len(plan) <= len(bot)
            bot_optimal = all(a in o.actions for a, o in zip(bot, sets, strict=True))
            assert bot_optimal == (len(plan) == len(bot)), (eid, seed)
            assert sets[0].length == len(plan) and [o.length for o in psets] == list(range(len(plan), 0, -1))
            assert all(a == first_choice(o.actions) for a, o in zip(plan, psets, strict=True))
            longer += len(plan) < len(bot)
            replay = gymnasium.make(eid)  # the plan succeeds, exactly at its last action
            replay.reset(seed=seed)
            for t, a in enumerate(plan):
                _, reward, terminated, truncated, _ = replay.step(a)
                assert terminated == (t == len(plan) - 1) and not truncated
            assert reward > 0
    if distribution == "babyai":
        assert longer > 0  # the bot is not always optimal (PickUpThenGoTo drops, detours)


def test_codec_restores_the_state_that_later_steps_see() -> None:
    """After random actions, restoring a snapshot makes the env behave as a deep copy taken then: same
    observations, rewards and ends for the same following actions; and equal snapshots for equal states."""
    rng = random.Random(3)
    for family in FAMILIES:
        for eid, seed, _ in _scenarios("babyai", family, 3, start=120):
            env = gymnasium.make(eid)
            env.reset(seed=seed)
            u = env.unwrapped
            codec = StateCodec(u)
            for _ in range(rng.randrange(0, 12)):
                _, _, term, _, _ = env.step(rng.randrange(6))
                if term:
                    break
            else:
                snap, twin = codec.snapshot(), copy.deepcopy(env)
                for _ in range(rng.randrange(1, 10)):  # wander off, then come back
                    _, _, term, _, _ = env.step(rng.randrange(6))
                    if term:
                        break
                codec.restore(snap)
                assert codec.snapshot() == snap
                u.step_count = twin.unwrapped.step_count
                for _ in range(10):
                    a = rng.randrange(6)
                    o1, r1, t1, tr1, _ = env.step(a)
                    o2, r2, t2, tr2, _ = twin.step(a)
                    assert (r1, t1, tr1) == (r2, t2, tr2)
                    assert np.array_equal(o1["image"], o2["image"]) and o1["direction"] == o2["direction"]
                    assert np.array_equal(u.grid.encode(), twin.unwrapped.grid.encode())
                    if t1:
                        break


@pytest.mark.parametrize("distribution", ["babyai", "minicity"])
def test_tracked_positions_equal_minigrids_scan_after_every_drop(distribution: str) -> None:
    """The search's drop update (read from the codec) gives every description the same obj_poss, in the
    same order, as minigrid's update_objs_poss (a scan of every cell), and keeps the same obj_set."""
    rng, drops, moved = random.Random(5), 0, 0
    for family in ("PickUp", "PickUpThenGoTo", "PutNext"):
        for eid, seed, _ in _scenarios(distribution, family, 6, start=300):
            env = gymnasium.make(eid)
            env.reset(seed=seed)
            u = env.unwrapped
            codec = StateCodec(u)
            for _ in range(60):  # a walk that picks up and drops often
                a = rng.choice((0, 1, 2, 2, 3, 4))
                carrying = u.carrying is not None
                sets = [d.obj_set for d in codec.descs]
                _, _, term, _, _ = env.step(a)
                if term:
                    break
                if a == 4:
                    drops += 1
                    moved += carrying and u.carrying is None
                    scanned = [list(d.obj_poss) for d in codec.descs]
                    tracked_positions(codec)
                    assert [d.obj_poss for d in codec.descs] == scanned, (eid, seed)
                    assert all(d.obj_set is s for d, s in zip(codec.descs, sets, strict=True))
    assert drops > 50 and moved > 5  # the walks did drop objects somewhere new


@pytest.mark.parametrize("distribution", ["babyai", "minicity"])
def test_the_snapshot_after_a_move_reads_only_what_a_move_changes(distribution: str) -> None:
    """after_move (the search's snapshot after a turn or a step forward) equals a full snapshot, on walks
    that also pick up, drop and toggle between the moves."""
    rng, moves = random.Random(8), 0
    for family in FAMILIES:
        for eid, seed, _ in _scenarios(distribution, family, 4, start=400):
            env = gymnasium.make(eid)
            env.reset(seed=seed)
            codec = StateCodec(env.unwrapped)
            for _ in range(60):
                a, before = rng.randrange(6), codec.snapshot()
                _, _, term, _, _ = env.step(a)
                if term:
                    break
                if a in (0, 1, 2):
                    moves += 1
                    assert codec.after_move(before) == codec.snapshot(), (eid, seed, a)
    assert moves > 200


def test_lower_bound_never_exceeds_the_true_distance() -> None:
    for family in FAMILIES:
        for eid, seed, plan in _scenarios("babyai", family, 4, start=200):
            env = gymnasium.make(eid)
            env.reset(seed=seed)
            sets = label_plan(env, plan)
            env.reset(seed=seed)
            codec = StateCodec(env.unwrapped)
            for a, o in zip(plan, sets, strict=True):
                h = lower_bound(codec, codec.snapshot())
                assert 1 <= h <= o.length
                env.step(a)


def test_pose_tables_are_exact_on_the_open_room() -> None:
    dist, face = pose_tables(8, 8)
    pose = (3 * 8 + 3) * 4 + 0  # (3, 3) facing right
    assert dist[pose, pose] == 0
    assert dist[pose, (3 * 8 + 5) * 4 + 0] == 2  # two steps forward
    assert dist[pose, (3 * 8 + 3) * 4 + 2] == 2  # turn around
    assert face[3 * 8 + 4, pose] == 0  # already facing (4, 3)
    assert face[3 * 8 + 2, pose] == 2  # (2, 3) is behind: turn around
    assert dist[pose, (0 * 8 + 3) * 4 + 0] >= 10**6  # the border is never entered


def test_tie_order_is_a_fixed_permutation_of_the_actions() -> None:
    assert sorted(TIE_ORDER) == list(range(6)) and TIE_ORDER[0] == 2  # go forward first
    assert first_choice((0, 1)) == 0 and first_choice((0, 2)) == 2 and first_choice((4,)) == 4
