"""``cofine data generate --distribution textworld``: seeded TextWorld games played by the expert, as episodes.

Episode i of a split is challenge ``challenges[i % len(challenges)]`` (the mix interleaved) with game seed
``seed_base(split, seed) + i``; the four splits (train, cal, val, ood) and the dataset seeds never share a
game seed. Games are generated in worker processes and cached (:mod:`cofine.textworld.games`), so the
result does not depend on ``workers`` or on the cache. Each line of the episodes file is one episode
(docs/contracts.md, "Episodes") with a ``game`` key naming the game (challenge, tw-make arguments, seed),
which readers of episodes ignore and :class:`cofine.textworld.TextWorldTask` replays.
"""

from __future__ import annotations

import json
import sys
from collections import Counter
from collections.abc import Sequence
from pathlib import Path

from cofine.errors import CofineError
from cofine.textworld.games import check_challenges, game_spec, require_textworld

SPLITS = ("train", "cal", "val", "ood")
DEFAULT_SIZES = {"train": 400, "cal": 100, "val": 100, "ood": 40}
MAX_N = 100_000  # games per split, so that seed ranges never overlap


def seed_base(split: str, seed: int = 0) -> int:
    """First game seed of a split; the ranges of distinct (seed, split) are disjoint."""
    return (seed * len(SPLITS) + SPLITS.index(split)) * MAX_N


def _job(args: tuple) -> tuple[int, dict, dict]:
    from cofine.textworld.play import make_episode

    i, challenge, split, game_seed, horizon_cap, cache = args
    line, stats = make_episode(game_spec(challenge, split, game_seed), i, split, horizon_cap,
                               Path(cache) if cache else None)
    return i, line, stats


def generate_textworld(split: str, n: int, seed: int = 0, challenges: Sequence[str] | None = None,
                       workers: int = 2, horizon_cap: int = 64, progress: bool = True,
                       cache: str | Path | None = None) -> tuple[list[dict], dict]:
    """``n`` episodes (episodes-file lines, each with ``game``) of one split and their stats.

    ``stats``: ``n``, ``challenges`` (count each), ``steps``, ``k_mean``/``k_max`` (options per step),
    ``admissible_max``, ``truncated_steps`` and ``truncated_share`` (steps whose admissible commands were
    cut to the 26 labels), ``answer_positions`` (how often the expert's command sat at each index),
    ``games_cached``."""
    require_textworld()
    if split not in SPLITS:
        raise CofineError(f"unknown TextWorld split {split!r}; choose one of {', '.join(SPLITS)}")
    if isinstance(n, bool) or not isinstance(n, int) or not 0 < n <= MAX_N:
        raise CofineError(f"the number of games must be in 1..{MAX_N}, got {n!r}; pass e.g. --n 100")
    if horizon_cap <= 0 or workers <= 0:
        raise CofineError("the horizon cap and the number of workers must be positive")
    names = check_challenges(challenges)
    base = seed_base(split, seed)
    jobs = [(i, names[i % len(names)], split, base + i, horizon_cap, str(cache) if cache else None)
            for i in range(n)]
    from tqdm import tqdm

    bar = tqdm(total=n, desc=f"textworld/{split}", unit="game", disable=not progress, file=sys.stderr)
    results: list[tuple[int, dict, dict]] = []
    try:
        if workers == 1:
            for job in jobs:
                results.append(_job(job))
                bar.update(1)
        else:
            _pool(jobs, workers, results, bar)
    finally:
        bar.close()
    results.sort(key=lambda r: r[0])
    lines = [r[1] for r in results]
    return lines, summarize([r[2] for r in results], lines)


def cached_games(split: str, n: int, seed: int = 0, challenges: Sequence[str] | None = None) -> int:
    """How many of the split's ``n`` games the game cache holds already (what ``--plan`` need not count)."""
    from cofine.textworld.games import cache_dir

    names, base, root = check_challenges(challenges), seed_base(split, seed), cache_dir()
    return sum((root / game_spec(names[i % len(names)], split, base + i).key() / "game.z8").is_file()
               for i in range(n))


def _pool(jobs: list, workers: int, results: list, bar) -> None:
    """The jobs on ``workers`` processes; a Ctrl-C reaches the parent only (as the BabyAI generator)."""
    from cofine.envs.dataset import stoppable_pool

    with stoppable_pool(min(workers, len(jobs))) as pool:
        for r in pool.imap_unordered(_job, jobs):
            results.append(r)
            bar.update(1)


def summarize(stats: list[dict], lines: list[dict]) -> dict:
    ks = [k for s in stats for k in s["k"]]
    truncated = sum(t for s in stats for t in s["truncated"])
    positions = Counter(a for s in stats for a in s["answers"])
    return {
        "n": len(lines),
        "challenges": dict(Counter(line["group"] for line in lines)),
        "steps": len(ks),
        "k_mean": round(sum(ks) / len(ks), 3),
        "k_max": max(ks),
        "admissible_max": max(a for s in stats for a in s["admissible"]),
        "truncated_steps": truncated,
        "truncated_share": round(truncated / len(ks), 4),
        "answer_positions": {str(k): positions[k] for k in sorted(positions)},
        "games_cached": sum(s["cached"] for s in stats),
    }


def write_textworld_episodes(path: str | Path, lines: list[dict], overwrite: bool = False) -> None:
    """An episodes file (docs/contracts.md) of these lines, atomically; each keeps its ``game`` key."""
    from cofine.episodes import KIND, SCHEMA, episode_from_dict
    from cofine.io import atomic_open

    for i, line in enumerate(lines):
        episode_from_dict(line, f"episode {i}")
    with atomic_open(path, "w", overwrite=overwrite) as f:
        f.write(json.dumps({"kind": KIND, "schema": SCHEMA}) + "\n")
        for line in lines:
            f.write(json.dumps(line, ensure_ascii=False, separators=(",", ":")) + "\n")
