"""`cofine data generate|stats`: scenario datasets from D / D′ (paper §4.1, §4.4) and their statistics."""

from __future__ import annotations

import argparse
import statistics
import time
from collections import defaultdict
from pathlib import Path

from cofine.actions import DEFAULT_EXPERT
from cofine.errors import CofineError


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser("data", help="generate scenario datasets and print their statistics")
    sub = p.add_subparsers(dest="data_command", required=True)

    g = sub.add_parser(
        "generate",
        help="write one split (train/cal/val) of scenarios with expert plans as JSON Lines",
        description="Scenarios xi ~ D (babyai, 8x8) or D' (minicity, 3x5) with BabyAIBot plans checked "
        "by replay. Defaults are the paper's sizes: babyai 4000 train / 400 cal / 400 val, minicity 80 val.",
    )
    g.add_argument("--distribution", required=True,
                   help="babyai (D), minicity (D') or textworld (games of the textworld extra, as episodes)")
    g.add_argument("--split", required=True,
                   help="train, cal or val (splits never share a seed); textworld also ood (larger games)")
    g.add_argument("--n", default=None, help="number of scenarios (default: the paper's size)")
    g.add_argument("--seed", default="0", help="dataset seed (default 0)")
    g.add_argument("--families", default=None, help="comma list, e.g. GoTo,PickUp (default: all four); "
                   "textworld: challenges, e.g. cooking,treasure,simple (default: all three)")
    g.add_argument("--workers", default="2", help="worker processes (default 2)")
    g.add_argument("--horizon-cap", default="64", help="longest accepted plan (default 64)")
    g.add_argument("--expert", default=DEFAULT_EXPERT,
                   help="whose actions label the steps: bot (BabyAIBot, default) or optimal (the exact "
                   "shortest-plan expert; every step records the optimal set O(t) either way); babyai/minicity")
    g.add_argument("--out", required=True, metavar="FILE", help="JSON Lines file to write")
    g.add_argument("--overwrite", action="store_true", help="replace FILE if it exists")
    g.add_argument("--no-progress", action="store_true", help="no progress bar")
    g.set_defaults(func=run_generate)

    s = sub.add_parser("stats", help="counts and horizons per family of a dataset file")
    s.add_argument("file", metavar="FILE", help="dataset JSON Lines file")
    s.set_defaults(func=run_stats)


def _int(value: str | None, flag: str, example: str) -> int | None:
    if value is None:
        return None
    try:
        return int(value)
    except ValueError:
        raise CofineError(f"{flag} must be an integer, got {value!r}; pass e.g. {flag} {example}") from None


def run_generate(args: argparse.Namespace) -> int:
    from cofine.envs.dataset import DEFAULT_SIZES, check_expert, check_families, generate_dataset, seed_base
    from cofine.envs.dataset_file import META_KIND, meta_path
    from cofine.envs.objects import check_distribution
    from cofine.io import atomic_files, dump_jsonl, sha256_file, to_json, versions

    if args.distribution == "textworld":
        if args.expert != DEFAULT_EXPERT:
            raise CofineError("--expert is for babyai and minicity; textworld games are labelled by their own "
                              "walkthrough, drop --expert")
        return run_generate_textworld(args)
    dist = check_distribution(args.distribution)
    try:
        expert = check_expert(args.expert)
    except CofineError as err:
        raise CofineError(f"--expert: {err}") from None
    n = _split_size(args, DEFAULT_SIZES[dist], "scenarios")
    families = check_families(args.families.split(",") if args.families is not None else None)
    seed, workers, cap, out = _generation_args(args)

    t0 = time.perf_counter()
    records, stats = generate_dataset(
        dist,
        args.split,
        n,
        seed=seed,
        families=families,
        workers=workers,
        horizon_cap=cap,
        progress=not args.no_progress,
        expert=expert,
    )
    elapsed = time.perf_counter() - t0
    with atomic_files(overwrite=args.overwrite) as files:  # the dataset first, its meta (the marker) last
        with files.open(out) as f:
            dump_jsonl(f, records)
        meta = {
            "kind": META_KIND,
            "schema": 1,
            "dataset": out.name,
            "sha256": sha256_file(files.temp_of(out)),
            "config": {
                "distribution": dist,
                "split": args.split,
                "n": n,
                "seed": seed,
                "families": list(families),
                "horizon_cap": cap,
                "expert": expert,
                "seed_base": seed_base(dist, args.split, seed),
            },
            "stats": stats,
            "versions": versions(),
        }
        with files.open(meta_path(out)) as f:
            f.write(to_json(meta, out, indent=2, sort_keys=True) + "\n")
    rej = stats["rejections"]
    fams = ", ".join(f"{f} {c}" for f, c in stats["families"].items())
    print(
        f"wrote {stats['n']} {dist}/{args.split} scenarios to {out} in {elapsed:.1f}s "
        f"({stats['n'] / elapsed:.1f} scenarios/s, {workers} workers; {expert} expert's labels, O(t) at every step)"
    )
    print(f"families: {fams}")
    print(
        f"seeds tried: {stats['attempts']}, rejected: {sum(rej.values())}"
        + (" (" + ", ".join(f"{k} {v}" for k, v in rej.items()) + ")" if rej else "")
    )
    return 0


def _split_size(args: argparse.Namespace, sizes: dict, unit: str) -> int:
    """--split checked against ``sizes`` (split -> default size) and --n, defaulting to the split's size."""
    if args.split not in sizes:
        raise CofineError(f"unknown split {args.split!r}; choose one of {', '.join(sizes)}")
    n = _int(args.n, "--n", "100")
    n = sizes[args.split] if n is None else n
    if n <= 0:
        raise CofineError(f"--n must be a positive number of {unit}, got {n}; pass e.g. --n 100")
    return n


def _generation_args(args: argparse.Namespace) -> tuple[int, int, int, Path]:
    """--seed, --workers, --horizon-cap, and --out checked, locked and checked again under the lock (a
    writer may have finished it meanwhile)."""
    from cofine.io import check_output_file
    from cofine.locks import lock_output

    seed = _int(args.seed, "--seed", "0")
    workers = _int(args.workers, "--workers", "2")
    cap = _int(args.horizon_cap, "--horizon-cap", "64")
    out = check_output_file(args.out, "--out", args.overwrite)
    lock_output(out)
    check_output_file(out, "--out", args.overwrite)
    return seed, workers, cap, out


def run_generate_textworld(args: argparse.Namespace) -> int:
    from cofine.textworld.games import check_challenges
    from cofine.textworld.generate import DEFAULT_SIZES, SPLITS, generate_textworld, write_textworld_episodes

    n = _split_size(args, {s: DEFAULT_SIZES[s] for s in SPLITS}, "games")
    challenges = check_challenges(args.families.split(",") if args.families is not None else None)
    seed, workers, cap, out = _generation_args(args)
    t0 = time.perf_counter()
    lines, stats = generate_textworld(args.split, n, seed=seed, challenges=challenges, workers=workers,
                                      horizon_cap=cap, progress=not args.no_progress)
    write_textworld_episodes(out, lines, overwrite=args.overwrite)
    elapsed = time.perf_counter() - t0
    fams = ", ".join(f"{c} {k}" for c, k in stats["challenges"].items())
    print(f"wrote {stats['n']} textworld/{args.split} episodes ({stats['steps']} steps) to {out} in "
          f"{elapsed:.1f}s ({workers} workers, {stats['games_cached']} games from the cache)")
    print(f"challenges: {fams}; options per step: mean {stats['k_mean']}, max {stats['k_max']} "
          f"(admissible up to {stats['admissible_max']}); cut to 26: {stats['truncated_steps']} steps "
          f"({100 * stats['truncated_share']:.1f}%)")
    return 0


def run_stats(args: argparse.Namespace) -> int:
    from cofine.envs.dataset import read_dataset
    from cofine.prompts import prompt_styles, scenario_prompts

    records = read_dataset(args.file)
    by_family: dict[str, list[dict]] = defaultdict(list)
    for rec in records:
        by_family[rec["family"]].append(rec)
    dists = sorted({r["distribution"] for r in records})
    splits = sorted({r.get("split", "?") for r in records})
    print(f"{args.file}: {len(records)} scenarios, distribution {'/'.join(dists)}, split {'/'.join(splits)}")
    styles = prompt_styles()
    header = f"{'family':<16}{'count':>6}{'H min':>7}{'H med':>7}{'H max':>7}"
    header += "".join(f"{s + ' chars med/max':>24}" for s in styles)
    print(header)
    rows = [(fam, by_family[fam]) for fam in sorted(by_family)] + [("all", records)]
    for fam, recs in rows:
        hs = [r["horizon"] for r in recs]
        line = f"{fam:<16}{len(recs):>6}{min(hs):>7}{statistics.median(hs):>7g}{max(hs):>7}"
        for style in styles:
            lens = [len(p) for r in recs for p in scenario_prompts(r, style)]
            line += f"{f'{statistics.median(lens):g}/{max(lens)}':>24}"
        print(line)
    from cofine.envs.dataset_file import has_optimal_sets

    if has_optimal_sets(records):
        print_optimal_stats(rows)
    return 0


def print_optimal_stats(rows: list[tuple[str, list[dict]]]) -> None:
    """Against the optimal sets O(t): per family the share of steps whose label is optimal (on a shortest
    plan) and tied (|O(t)| > 1), how many actions longer the bot's plans are than the shortest, and the
    share of scenarios with at least one suboptimal / tied step (calibration scores a scenario by its
    worst step); per labelled action the same counts over all steps."""
    from cofine.actions import ACTIONS

    print(f"\nagainst O(t) (labels: {'/'.join(sorted({r['expert'] for _, recs in rows for r in recs}))})")
    print(f"{'family':<16}{'steps':>7}{'label optimal':>15}{'tied':>8}{'bot +actions':>14}{'bot longer':>12}"
          f"{'scen. subopt.':>15}{'scen. tied':>12}")
    for fam, recs in rows:
        steps = [(a, s) for r in recs for a, s in zip(r["actions"], r["steps"], strict=True)]
        good = sum(a in s["optimal"] for a, s in steps)
        tied = sum(len(s["optimal"]) > 1 for _, s in steps)
        extra = [r["bot_horizon"] - r["steps"][0]["to_go"] for r in recs]
        sub_scn = sum(any(a not in s["optimal"] for a, s in zip(r["actions"], r["steps"], strict=True)) for r in recs)
        tied_scn = sum(any(len(s["optimal"]) > 1 for s in r["steps"]) for r in recs)
        print(f"{fam:<16}{len(steps):>7}{100 * good / len(steps):>14.1f}%{100 * tied / len(steps):>7.1f}%"
              f"{statistics.mean(extra):>14.2f}{sum(e > 0 for e in extra):>12}"
              f"{100 * sub_scn / len(recs):>14.1f}%{100 * tied_scn / len(recs):>11.1f}%")
    steps = [(a, s) for r in rows[-1][1] for a, s in zip(r["actions"], r["steps"], strict=True)]
    from cofine.envs.optimal import TIE_ORDER, first_choice

    fixed = sum(first_choice(tuple(s["optimal"])) == a for a, s in steps)
    turn_ties = [a for a, s in steps if 2 in s["optimal"] and ({0, 1} & set(s["optimal"]))]
    lr_ties = sum({0, 1} <= set(s["optimal"]) for _, s in steps)
    print(f"an always-optimal policy matches the label on at most {100 * sum(a in s['optimal'] for a, s in steps) / len(steps):.1f}% "
          f"of steps; the optimal expert's tie order ({', '.join(str(a) for a in TIE_ORDER)}) on {100 * fixed / len(steps):.1f}%")
    print(f"ties: forward with a turn {len(turn_ties)} steps (label forward in "
          f"{100 * turn_ties.count(2) / max(1, len(turn_ties)):.0f}%), left with right {lr_ties} steps")
    print(f"{'label action':<16}{'steps':>7}{'suboptimal':>12}{'tied':>7}{'only optimal':>14}")
    for i, name in enumerate(ACTIONS):
        mine = [s for a, s in steps if a == i]
        only = sum(s["optimal"] == [i] for _, s in steps)
        print(f"{name:<16}{len(mine):>7}{sum(i not in s['optimal'] for s in mine):>12}"
              f"{sum(len(s['optimal']) > 1 for s in mine):>7}{only:>14}")
