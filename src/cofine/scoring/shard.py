"""Process sharding for scoring under ``accelerate launch`` / ``torchrun`` (scale-out).

All processes build the same length-sorted batch plan; process r takes batches r, r+W, r+2W, ...
and the scored rows are all-gathered, so every process ends with the full result and rank 0 writes
the same file a single process would.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from typing import TypeVar

T = TypeVar("T")


def _state():
    """accelerate's process state; on a machine without CUDA it must be told to use CPU (gloo)."""
    import torch
    from accelerate import PartialState

    return PartialState(cpu=not torch.cuda.is_available())


@dataclass(frozen=True)
class Shard:
    """This process's place among ``world`` scoring processes."""

    rank: int = 0
    world: int = 1

    @classmethod
    def single(cls) -> Shard:
        return cls(0, 1)

    @classmethod
    def from_env(cls) -> Shard:
        """Join the launcher's process group (gloo on CPU, NCCL on GPU) when ``WORLD_SIZE`` > 1."""
        if int(os.environ.get("WORLD_SIZE", "1")) <= 1:
            return cls.single()
        state = _state()
        return cls(state.process_index, state.num_processes)

    @property
    def is_main(self) -> bool:
        return self.rank == 0

    def take(self, items: list[T]) -> list[T]:
        """This process's deterministic share: every ``world``-th item starting at ``rank``."""
        return items[self.rank :: self.world]


def device_for(shard: Shard) -> str | None:
    """The accelerator device of this process under a multi-process launch (``None`` = default policy)."""
    if shard.world <= 1:
        return None
    dev = _state().device
    return str(dev) if dev.type == "cuda" else None


def gather_rows(rows: dict[int, T], shard: Shard) -> dict[int, T]:
    """Union of every process's ``{index: row}`` (identity for a single process)."""
    if shard.world <= 1:
        return rows
    from accelerate.utils import gather_object

    merged: dict[int, T] = {}
    for part in gather_object([rows]):
        merged.update(part)
    return merged


def common_keys(keys: set[int], shard: Shard) -> set[int]:
    """The keys every process holds (identity for a single process)."""
    if shard.world <= 1:
        return keys
    from accelerate.utils import gather_object

    parts = gather_object([sorted(keys)])
    return set.intersection(*(set(p) for p in parts))


def barrier(shard: Shard) -> None:
    if shard.world > 1:
        _state().wait_for_everyone()
