"""Step-level training pairs (ℓᵢ(t), τᵢ(t)) from M_train and seeded random mini-batches (Alg. 2 line 4).

M_train and M_cal are episodes (:mod:`cofine.episodes`): an episodes file as it is, or a BabyAI/minicity
dataset whose prompts ``cofine.prompts.episodes_from_records`` builds in ``data.style``. Every step t
of every episode i becomes one pair with its own number of options; prompts are tokenised once (the
scorer's ``encode_prompts``, the answer prefix of the step's K included) and kept in memory.
Mini-batches are drawn across scenarios and steps; the order of epoch e is a function of (seed, e)
only, so a resumed run sees exactly the batches an uninterrupted one would.
"""

from __future__ import annotations

import hashlib
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from cofine.actions import NUM_ACTIONS
from cofine.episodes import Episode
from cofine.errors import CofineError


def check_records(records: Sequence[dict], source: str) -> None:
    """Every record needs an id and ≥ 1 action, each an integer in 0..5, else CofineError naming it."""
    if not records:
        raise CofineError(f"{source} holds no scenarios; generate one with `cofine data generate`")
    for line, rec in enumerate(records, 1):
        sid = rec.get("id", f"line {line}")
        acts = rec.get("actions")
        if not isinstance(acts, list) or not acts:
            raise CofineError(f"{source}: scenario {sid} has no actions list; regenerate the dataset")
        for t, a in enumerate(acts):
            if isinstance(a, bool) or not isinstance(a, int) or not 0 <= a < NUM_ACTIONS:
                raise CofineError(
                    f"{source}: scenario {sid} has action {a!r} at step {t}, outside the six options "
                    f"0..{NUM_ACTIONS - 1}; fix or regenerate the dataset with `cofine data generate`"
                )


def load_records(path: str | Path | None, key: str, digest: Any = None) -> list[dict]:
    """Read and check a scenario dataset named by config key ``key`` (data.train / data.cal); ``digest``
    (a hashlib object) receives the bytes as read."""
    if path is None:
        raise CofineError(f"no {key} dataset given; pass --{key.split('.')[-1]} FILE.jsonl or set {key}")
    from cofine.envs.dataset_file import read_dataset

    records = read_dataset(path, digest)
    check_records(records, str(path))
    return records


def optimal_tables(records: Sequence[dict], source: str) -> list[np.ndarray]:
    """Per scenario record, O(t) of each step as an (H, 6) bool array; a CofineError if they lack it."""
    from cofine.envs.dataset_file import require_optimal_sets

    require_optimal_sets(records, source, "labels=optimal_set")
    out = []
    for rec in records:
        table = np.zeros((len(rec["steps"]), NUM_ACTIONS), dtype=bool)
        for t, step in enumerate(rec["steps"]):
            table[t, step["optimal"]] = True
        out.append(table)
    return out


@dataclass
class SplitData:
    """One training input (M_train or M_cal) as read once: its episodes, the sha256 of exactly the bytes
    they came from, and with ``labels: optimal_set`` each episode's O(t) table."""

    episodes: list[Episode]
    sha256: str
    optimal: list[np.ndarray] | None = None


def read_split(path: str | Path | None, key: str, style: str, optimal: bool = False) -> SplitData:
    """The episodes of config key ``key`` (data.train / data.cal): an episodes file, or a BabyAI/minicity
    dataset turned into episodes with prompts in ``style``; ``optimal`` also reads O(t) (datasets only)."""
    from cofine.episodes import is_episodes_file, read_episodes
    from cofine.prompts import episodes_from_records

    digest = hashlib.sha256()
    if path is not None and is_episodes_file(path):
        if optimal:
            raise CofineError(f"{key} {path} is an episodes file, which has no optimal sets O(t); labels=optimal_set "
                              "needs a BabyAI/minicity dataset from `cofine data generate`, or labels=expert")
        episodes = read_episodes(path, digest)
        return SplitData(episodes, digest.hexdigest())
    records = load_records(path, key, digest)
    tables = optimal_tables(records, str(path)) if optimal else None
    return SplitData(episodes_from_records(records, style), digest.hexdigest(), tables)


@dataclass
class StepPairs:
    """All step pairs of a dataset: N token sequences, their options and the right ones."""

    input_ids: list[list[int]]  # N sequences, answer prefix included, no padding
    targets: np.ndarray  # (N,) int64, τᵢ(t)
    families: list[str]  # (N,) mission family of each pair
    scenario: np.ndarray  # (N,) index of the scenario in the dataset
    step: np.ndarray  # (N,) t
    num_options: np.ndarray | None = None  # (N,) K of each step; None = six at every step
    optimal: np.ndarray | None = None  # (N, 6) bool O(t) of each step (labels: optimal_set); None = unused

    def __len__(self) -> int:
        return len(self.input_ids)

    def ks(self, idx: np.ndarray) -> list[int]:
        """The number of options of the pairs ``idx``."""
        if self.num_options is None:
            return [NUM_ACTIONS] * len(idx)
        return [int(k) for k in self.num_options[idx]]


def build_pairs(episodes: Sequence[Episode], encode: Callable[[list[str], list[int]], list[list[int]]]) -> StepPairs:
    """One pair per (episode, step); ``encode(prompts, ks)`` maps prompts to token ids (scorer's tokenisation)."""
    prompts = [s.prompt for e in episodes for s in e.steps]
    ks = [s.k for e in episodes for s in e.steps]
    return StepPairs(
        input_ids=encode(prompts, ks),
        targets=np.asarray([a for e in episodes for a in e.answers], dtype=np.int64),
        families=[e.group for e in episodes for _ in e.steps],
        scenario=np.asarray([i for i, e in enumerate(episodes) for _ in e.steps], dtype=np.int64),
        step=np.asarray([t for e in episodes for t in range(e.horizon)], dtype=np.int64),
        num_options=np.asarray(ks, dtype=np.int64),
    )


def steps_in_epoch(pool_size: int, batch_size: int, steps_per_epoch: int | None) -> int:
    """Mini-batches in an epoch: ``steps_per_epoch`` or one pass (⌊pool / B⌋, at least 1)."""
    return steps_per_epoch if steps_per_epoch is not None else max(1, pool_size // batch_size)


def epoch_batches(pool: np.ndarray, n_steps: int, batch_size: int, seed: int, epoch: int,
                  targets: np.ndarray | None = None) -> np.ndarray:
    """(n_steps, B) pair indices for ``epoch``: successive random permutations of ``pool``, or with
    ``targets`` ((N,) each pair's right option: class-balanced sampling) draws with replacement in which
    every target value present in the pool is equally likely.

    Sampling is without replacement within each pass over the pool; the generator is seeded by
    (seed, epoch) so any epoch can be reproduced on its own (resume, every DDP rank alike).
    """
    rng = np.random.default_rng([seed, epoch])
    need = n_steps * batch_size
    if targets is not None:
        _, inverse, counts = np.unique(targets[pool], return_inverse=True, return_counts=True)
        p = 1.0 / counts[inverse]  # (|pool|,) each class's pairs share an equal total
        return rng.choice(pool, size=need, replace=True, p=p / p.sum()).reshape(n_steps, batch_size)  # (S, B)
    chunks, have = [], 0
    while have < need:
        chunks.append(rng.permutation(pool))
        have += len(pool)
    return np.concatenate(chunks)[:need].reshape(n_steps, batch_size)  # (S, B)


def collate(
    pairs: StepPairs, idx: np.ndarray, pad_id: int, device: torch.device | str = "cpu"
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Right-padded batch: input_ids (B, T), attention_mask (B, T), targets (B,)."""
    seqs = [pairs.input_ids[i] for i in idx]
    width = max(len(s) for s in seqs)
    ids = torch.full((len(seqs), width), pad_id, dtype=torch.long)  # (B, T)
    mask = torch.zeros((len(seqs), width), dtype=torch.long)  # (B, T)
    for r, s in enumerate(seqs):
        ids[r, : len(s)] = torch.tensor(s, dtype=torch.long)
        mask[r, : len(s)] = 1
    targets = torch.as_tensor(pairs.targets[idx], dtype=torch.long)  # (B,)
    return ids.to(device), mask.to(device), targets.to(device)
