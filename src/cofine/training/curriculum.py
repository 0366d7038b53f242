"""Phase-based curriculum (§4.1 "Models and Training Setup", Appendix B); see docs/training.md.

Phase p starts at epoch ``start_epochs[p]`` (1-based) and lasts until the next phase starts. Its pool
of step pairs is *every* pair of family ``families[p]`` plus a fixed random subset of ``retain[p]``
pairs drawn (uniformly, without replacement, seeded by (seed, p)) from the pairs of the earlier
families ``families[:p]``. ``retain[0]`` has nothing before it and so has no effect. Disabled
curriculum: one phase, every pair of every family, from epoch 1.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from cofine.envs import FAMILIES
from cofine.errors import CofineError


@dataclass(frozen=True)
class Phase:
    index: int
    family: str | None  # None = every family (no curriculum)
    start_epoch: int  # 1-based, inclusive
    retain: int  # pairs kept from earlier families


def check_schedule(cur) -> None:
    """Validate a ``CurriculumSection``: equal lengths, known families, epochs 1 < ... increasing."""
    if not cur.enabled:
        return
    n = len(cur.families)
    if n == 0:
        raise CofineError("curriculum.families is empty; list the phases' families or set curriculum=off")
    if len(cur.start_epochs) != n or len(cur.retain) != n:
        raise CofineError(
            f"curriculum.start_epochs ({len(cur.start_epochs)}), curriculum.families ({n}) and "
            f"curriculum.retain ({len(cur.retain)}) must have one entry per phase"
        )
    for fam in cur.families:  # the families are the episodes' groups: checked against the data (build_pools)
        if not isinstance(fam, str) or not fam:
            raise CofineError(f"curriculum.families must be non-empty names (episode groups), got {fam!r}")
    if len(set(cur.families)) != n:
        raise CofineError(f"curriculum.families lists a family twice: {cur.families}; give each phase its own")
    if cur.start_epochs[0] != 1:
        raise CofineError(f"curriculum.start_epochs must begin at epoch 1, got {cur.start_epochs}")
    if any(b <= a for a, b in zip(cur.start_epochs, cur.start_epochs[1:], strict=False)):
        raise CofineError(f"curriculum.start_epochs must be strictly increasing, got {cur.start_epochs}")
    if any(r < 0 for r in cur.retain):
        raise CofineError(f"curriculum.retain must be >= 0, got {cur.retain}")


def make_phases(cur) -> list[Phase]:
    if not cur.enabled:
        return [Phase(0, None, 1, 0)]
    return [Phase(i, f, s, r) for i, (f, s, r) in enumerate(zip(cur.families, cur.start_epochs, cur.retain, strict=True))]


def phase_at(phases: Sequence[Phase], epoch: int) -> Phase:
    """The phase active at 1-based ``epoch``."""
    active = [p for p in phases if p.start_epoch <= epoch]
    return active[-1]


def build_pools(
    phases: Sequence[Phase], pair_families: Sequence[str], seed: int, source: str = "the training set"
) -> list[np.ndarray]:
    """Pair indices of each phase's pool (sorted int64 arrays); no data for a phase → CofineError."""
    fams = np.asarray(pair_families, dtype=object)
    pools = []
    for ph in phases:
        if ph.family is None:
            pools.append(np.arange(len(fams), dtype=np.int64))
            continue
        own = np.flatnonzero(fams == ph.family)
        if own.size == 0 and ph.family not in FAMILIES and ph.family not in set(fams.tolist()):
            present = ", ".join(sorted(set(fams.tolist())))
            raise CofineError(
                f"curriculum phase {ph.index + 1} names unknown mission family {ph.family!r}: no episode of "
                f"{source} has that group (its groups: {present}); fix curriculum.families"
            )
        if own.size == 0:
            raise CofineError(
                f"curriculum phase {ph.index + 1} (family {ph.family}, from epoch {ph.start_epoch}) has no "
                f"training data in {source}; generate that family or drop it from curriculum.families"
            )
        earlier = [p.family for p in phases[: ph.index]]
        before = np.flatnonzero(np.isin(fams, earlier)) if earlier else np.zeros(0, dtype=np.int64)
        k = min(ph.retain, before.size)
        rng = np.random.default_rng([seed, 0x0C0F, ph.index])
        kept = rng.choice(before, size=k, replace=False) if k else np.zeros(0, dtype=np.int64)
        pools.append(np.sort(np.concatenate([own, kept]).astype(np.int64)))
    return pools


def unscheduled_families(phases: Sequence[Phase], pair_families: Sequence[str]) -> list[str]:
    """Families present in the data that no phase trains on (to warn about)."""
    if any(p.family is None for p in phases):
        return []
    named = {p.family for p in phases}
    return sorted(set(pair_families) - named)
