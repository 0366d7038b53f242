"""Checks of `cofine plan`'s arguments that must run before any model is loaded.

Kept apart from ``cli/plan.py`` so that the planner CLI needs one call: :func:`check_plan_args`.
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path

from cofine.errors import CofineError
from cofine.io import check_output_file

# one closed-loop episode costs up to max_steps LLM calls: beyond this a run is a mistake, not a plan
MAX_PLAN_SCENARIOS = 100_000


def check_plan_scenarios(seed: int, n: int | None) -> None:
    """``--seed`` must be a non-negative integer and ``--n`` a count in 1..MAX_PLAN_SCENARIOS."""
    if seed < 0:
        raise CofineError(f"--seed {seed} is negative; scenario seeds are non-negative integers, e.g. --seed 0")
    if n is not None and not 1 <= n <= MAX_PLAN_SCENARIOS:
        raise CofineError(
            f"--n {n} is outside 1..{MAX_PLAN_SCENARIOS}; run at most {MAX_PLAN_SCENARIOS} scenarios per "
            "command (split a larger run over several --seed ranges and --out files)"
        )


def check_plan_numbers(args: argparse.Namespace) -> None:
    """``--batch-episodes`` a count >= 1 (0 was silently 1) and ``--abandon-after`` a finite number of
    seconds > 0 (NaN compared false with every deadline, so it silently turned abandonment off)."""
    batch = getattr(args, "batch_episodes", 1)
    if batch is not None and batch < 1:
        raise CofineError(f"--batch-episodes {batch} must be at least 1 (episodes run in lockstep), e.g. 8")
    after = getattr(args, "abandon_after", 600.0)
    if after is not None and not (math.isfinite(after) and after > 0):
        raise CofineError(f"--abandon-after {after} must be a finite number of seconds > 0, e.g. 600")


def check_gif_path(gif: str | None) -> None:
    """``--gif`` names a file to write (several episodes: PATH-<seed>.gif beside it), not a folder."""
    if gif is None:
        return
    p = Path(gif)
    if p.is_dir():
        raise CofineError(f"--gif {p} is a directory; give a file path such as {p / 'episode.gif'}")
    check_output_file(p, "--gif", overwrite=True)


def check_plan_args(args: argparse.Namespace) -> Path | None:
    """All of plan's pre-flight checks; returns the ``--out`` path (locked for this process) or None.

    ``--seed``/``--n`` ranges, ``--gif`` and ``--out`` not directories and writable, ``--out`` not
    existing unless ``--overwrite``, and one writer of ``--out`` (and its progress file) at a time.
    """
    from cofine.locks import lock_output

    check_plan_scenarios(args.seed, args.n)
    check_plan_numbers(args)
    check_gif_path(args.gif)
    if args.out is None:
        return None
    out = check_output_file(args.out, "--out", args.overwrite)
    lock_output(out)
    check_output_file(out, "--out", args.overwrite)  # again, locked: a writer may have finished it meanwhile
    return out
