"""Benchmark: generating the paper's 4,800 scenarios of D (4,000 train + 400 cal + 400 val).

    python bench/bench_data.py              # all 4,800 with 2 workers (target: <= 300 s)
    python bench/bench_data.py --n 400      # a subset, split 10/1/1 like the paper

Prints elapsed time and scenarios/s, the speed-up of ``--workers`` over a 1-worker baseline
measured in the same run (on ``--baseline-n`` scenarios), and the 4,800-scenario time projected
from the measured throughput against the 5-minute target.
"""

from __future__ import annotations

import argparse
import time

from cofine.envs import generate_dataset

PAPER = {"train": 4000, "cal": 400, "val": 400}
TARGET_S = 300.0


def timed(split: str, n: int, workers: int) -> tuple[float, dict]:
    t0 = time.perf_counter()
    _, stats = generate_dataset("babyai", split, n, workers=workers, progress=False)
    return time.perf_counter() - t0, stats


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--n", type=int, default=sum(PAPER.values()), help="total scenarios (default 4800)")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--baseline-n", type=int, default=200, help="scenarios for the 1-worker baseline")
    args = ap.parse_args()

    base_s, _ = timed("val", args.baseline_n, 1)
    base_rate = args.baseline_n / base_s
    print(f"baseline: {args.baseline_n} scenarios, 1 worker: {base_s:.1f} s ({base_rate:.1f} scenarios/s)")

    total = sum(PAPER.values())
    sizes = {s: max(1, round(args.n * k / total)) for s, k in PAPER.items()}
    elapsed, n_done, rejected = 0.0, 0, 0
    for split, n in sizes.items():
        s, stats = timed(split, n, args.workers)
        elapsed += s
        n_done += stats["n"]
        rejected += sum(stats["rejections"].values())
        print(f"  {split:<5} {n:>5} scenarios in {s:6.1f} s  rejections {stats['rejections'] or 'none'}")
    rate = n_done / elapsed
    projected = total / rate
    print(
        f"total: {n_done} scenarios in {elapsed:.1f} s = {rate:.1f} scenarios/s with {args.workers} workers "
        f"({rejected} seeds rejected)"
    )
    print(f"speed-up over the 1-worker baseline: {rate / base_rate:.2f}x")
    print(
        f"4,800 scenarios: {'measured' if n_done == total else 'projected'} {projected:.0f} s "
        f"(target <= {TARGET_S:.0f} s: {'OK' if projected <= TARGET_S else 'TOO SLOW'})"
    )


if __name__ == "__main__":
    main()
