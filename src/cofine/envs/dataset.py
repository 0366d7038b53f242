"""Scenario datasets M_train / M_cal / validation (paper §2 "Calibration dataset", §4.1, §4.4).

Record ``i`` of a split gets family ``families[i % len(families)]`` (equal counts ± 1) and is the
first candidate seed ``seed_base + i * SEED_STRIDE + j`` (j = 0, 1, ...) whose expert plan is
accepted (see :mod:`cofine.envs.expert`). ``seed_base`` is unique per (seed, distribution, split),
so splits never share a seed, and records depend only on their index: the same arguments give the
same records in the same order for any number of workers. Schema: docs/contracts.md, docs/datasets.md.

Every step also carries the optimal set O(t) and d(s_t), the fewest actions left (:mod:`cofine.envs.optimal`).
``expert`` picks the label, i.e. the actions the steps follow: ``bot`` (BabyAIBot, the default) or ``optimal``
(the exact optimal expert, ties broken in a fixed order). A scenario is accepted on the bot's plan either way,
so both experts give the same scenarios (seeds) and only the labels differ.
"""

from __future__ import annotations

import contextlib
import ctypes
import multiprocessing as mp
import multiprocessing.pool
import os
import signal
import sys
import threading
from collections import Counter
from collections.abc import Iterator, Sequence

from tqdm import tqdm

from cofine.actions import ACTIONS
from cofine.envs.dataset_file import DEFAULT_EXPERT, EXPERTS, SCHEMA, check_record, read_dataset  # noqa: F401  (the one reader)
from cofine.envs.expert import PlanRejected, make_env, replay, solve
from cofine.envs.levels import FAMILIES
from cofine.envs.objects import DISTRIBUTIONS, check_distribution
from cofine.envs.optimal import label_plan, optimal_plan
from cofine.envs.registry import env_id
from cofine.errors import CofineError

SPLITS: tuple[str, ...] = ("train", "cal", "val")
# Paper sizes (§4.1: 4,000 / 400 / 400 from D; §4.4: 80 validation scenarios from D′).
DEFAULT_SIZES: dict[str, dict[str, int]] = {
    "babyai": {"train": 4000, "cal": 400, "val": 400},
    "minicity": {"train": 80, "cal": 80, "val": 80},
}
SEED_STRIDE = 100  # candidate seeds per record
MAX_N = 100_000  # records per split, so that seed ranges never overlap
_SPLIT_SPAN = SEED_STRIDE * MAX_N


def seed_base(distribution: str, split: str, seed: int = 0) -> int:
    """First candidate seed of a split; ranges of distinct (seed, distribution, split) are disjoint."""
    slot = (seed * len(DISTRIBUTIONS) + DISTRIBUTIONS.index(distribution)) * len(SPLITS) + SPLITS.index(split)
    return slot * _SPLIT_SPAN


def check_families(families: Sequence[str] | None) -> tuple[str, ...]:
    """Validate a family list (None = all four); raise a one-line CofineError on a bad name."""
    if families is None:
        return FAMILIES
    fams = tuple(families)
    if not fams:
        raise CofineError(f"the family list is empty; name at least one of {','.join(FAMILIES)}, or leave it "
                          "unset for all four")
    bad = [f for f in fams if f not in FAMILIES]
    if bad:
        raise CofineError(f"unknown mission family {bad[0]!r}; choose from {','.join(FAMILIES)}")
    if len(set(fams)) != len(fams):
        raise CofineError(f"family list {','.join(fams)} repeats a family; name each family once")
    return fams


def check_expert(expert: str) -> str:
    """``expert`` if it is one of :data:`EXPERTS`, else a one-line CofineError."""
    if expert not in EXPERTS:
        raise CofineError(f"unknown expert {expert!r}; choose {' or '.join(EXPERTS)}")
    return expert


def _label(eid: str, seed: int, actions: list[int], steps: list[dict], env, expert: str):
    """The steps with O(t) and d(s_t) (``optimal``, ``to_go``) added, along the bot's plan or, for the optimal
    expert, along its own plan (then replayed for the percepts): ``(actions, steps, env)``."""
    search = make_env(eid, "search").unwrapped
    search.reset(seed=seed)
    if expert == "optimal":
        plan, sets = optimal_plan(search, upper=len(actions))
        if plan != actions:  # the same plan replays to the same percepts: only another one is replayed
            actions = plan
            env, steps = replay(eid, seed, actions)
    else:
        sets = label_plan(search, actions)
    for step, o in zip(steps, sets, strict=True):
        step["optimal"] = list(o.actions)
        step["to_go"] = o.length
    return actions, steps, env


def _solve(job: tuple[str, str, int, int, str, int, str]) -> tuple[int, dict | None, dict[str, int]]:
    """Worker: record ``i`` (or None if all its candidate seeds fail) and its rejection counts."""

    distribution, split, i, base, family, horizon_cap, expert = job
    eid = env_id(distribution, family)
    rejected: Counter[str] = Counter()
    for j in range(SEED_STRIDE):
        seed = base + i * SEED_STRIDE + j
        try:
            actions, steps, env = solve(eid, seed, horizon_cap)
        except PlanRejected as e:
            rejected[e.reason] += 1
            continue
        bot_horizon = len(actions)
        actions, steps, env = _label(eid, seed, actions, steps, env, expert)
        u = env.unwrapped
        record = {
            "schema": SCHEMA,
            "id": f"{distribution}-{split}-{i:05d}",
            "distribution": distribution,
            "split": split,
            "family": u.mission_family,
            "mission": u.mission,
            "env_id": eid,
            "seed": seed,
            "horizon": len(actions),
            "expert": expert,
            "bot_horizon": bot_horizon,
            "actions": actions,
            "action_names": [ACTIONS[a] for a in actions],
            "steps": steps,
        }
        return i, record, dict(rejected)
    return i, None, dict(rejected)


def generate_dataset(
    distribution: str,
    split: str,
    n: int,
    seed: int = 0,
    families: Sequence[str] | None = None,
    workers: int = 2,
    horizon_cap: int = 64,
    progress: bool = True,
    expert: str = DEFAULT_EXPERT,
) -> tuple[list[dict], dict]:
    """Generate ``n`` scenario records of one split; returns ``(records, stats)``.

    ``stats``: ``n``, ``attempts`` (seeds tried), ``rejections`` (reason -> count, sorted),
    ``families`` (family -> count). ``expert``: ``bot`` or ``optimal`` labels (see the module doc). Deterministic in its arguments except ``workers``/``progress``,
    which do not change the result.
    """
    check_distribution(distribution)
    if split not in SPLITS:
        raise CofineError(f"unknown split {split!r}; choose one of {', '.join(SPLITS)}")
    if isinstance(n, bool) or not isinstance(n, int) or n <= 0:
        raise CofineError(f"the number of scenarios must be a positive integer, got {n!r}; pass e.g. --n 100")
    if n > MAX_N:
        raise CofineError(f"at most {MAX_N} scenarios per split, got {n}; generate several splits/seeds")
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise CofineError(f"the seed must be a non-negative integer, got {seed!r}")
    if horizon_cap <= 0:
        raise CofineError(f"the horizon cap must be positive, got {horizon_cap}; pass e.g. --horizon-cap 64")
    if workers <= 0:
        raise CofineError(f"the number of workers must be positive, got {workers}; pass e.g. --workers 2")
    fams = check_families(families)
    check_expert(expert)
    base = seed_base(distribution, split, seed)
    jobs = [(distribution, split, i, base, fams[i % len(fams)], horizon_cap, expert) for i in range(n)]

    records: list[dict] = []
    rejections: Counter[str] = Counter()
    bar = tqdm(total=n, desc=f"{distribution}/{split}", unit="scn", disable=not progress, file=sys.stderr)
    try:
        if workers == 1:
            results = map(_solve, jobs)
            _consume(results, records, rejections, bar)
        else:
            _run_pool(jobs, workers, records, rejections, bar)
    finally:
        bar.close()
    stats = {
        "n": len(records),
        "attempts": len(records) + sum(rejections.values()),
        "rejections": dict(sorted(rejections.items())),
        "families": dict(Counter(r["family"] for r in records)),
    }
    return records, stats


def _ignore_sigint() -> None:
    """Pool initializer: Ctrl-C goes to the whole process group; only the parent handles it. And the
    worker ends with its parent (Linux): a parent stopped while it forked the pool (a sweep worker's
    SIGTERM, which stops the processes it knows of) could not stop the one being forked, which was left
    waiting on the pool's queue for good."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    parent = mp.parent_process()
    with contextlib.suppress(AttributeError, OSError):  # prctl is Linux's
        ctypes.CDLL(None, use_errno=True).prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG
    if parent is not None and os.getppid() != parent.pid:  # it was gone before that line
        os._exit(1)


@contextlib.contextmanager
def _sigint_held() -> Iterator[None]:
    """A Ctrl-C inside the block is raised at its end. Python runs a signal handler at its next chance,
    and a fork runs Python's at-fork hooks (logging's lock release among them): a KeyboardInterrupt raised
    inside one is reported as "Exception ignored" and dropped, so the Ctrl-C was lost and the command went
    on. Main thread only (elsewhere, and where SIGINT is not a Python handler, the block runs as is)."""
    handler = signal.getsignal(signal.SIGINT) if threading.current_thread() is threading.main_thread() else None
    if not callable(handler):
        yield
        return
    came: list[int] = []
    signal.signal(signal.SIGINT, lambda signum, frame: came.append(signum))
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, handler)
    if came:
        handler(signal.SIGINT, None)


@contextlib.contextmanager
def stoppable_pool(workers: int) -> Iterator[mp.pool.Pool]:
    """A process pool that one Ctrl-C stops at once. The workers ignore SIGINT, so the KeyboardInterrupt
    is raised in the parent only, which terminates the pool (no worker tracebacks, no worker dying while
    it holds the pool's queue lock, which is what made ``terminate`` hang); one that comes while the
    workers are forked is raised once they are (:func:`_sigint_held`)."""
    pool = None
    try:
        with _sigint_held():
            pool = _context().Pool(workers, initializer=_ignore_sigint)
        yield pool
        pool.close()
    except BaseException:
        if pool is not None:
            pool.terminate()
        raise
    finally:
        if pool is not None:
            pool.join()


def _run_pool(jobs: list, workers: int, records: list[dict], rejections: Counter, bar: tqdm) -> None:
    """Solve ``jobs`` on ``workers`` processes (:func:`stoppable_pool`)."""
    with stoppable_pool(workers) as pool:
        _consume(pool.imap(_solve, jobs, chunksize=4), records, rejections, bar)


def _context():
    """fork where the platform has it (fast, works from any __main__; the workers never touch
    torch), else spawn."""
    return mp.get_context("fork" if "fork" in mp.get_all_start_methods() else "spawn")


def _consume(results, records: list[dict], rejections: Counter, bar: tqdm) -> None:
    for i, record, rejected in results:
        rejections.update(rejected)
        if record is None:
            raise CofineError(
                f"record {i}: all {SEED_STRIDE} candidate seeds were rejected ({dict(rejected)}); "
                "raise --horizon-cap or choose other families"
            )
        records.append(record)
        bar.update(1)
