"""`cofine interventions LOG`: the summary of a human-help interventions log (help rate, outside-set choices,
agreement with the expert), computed from the log alone (docs/contracts.md, "Interventions log")."""

from __future__ import annotations

import argparse

from cofine.errors import CofineError
from cofine.io import atomic_write_json, sha256_file


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "interventions",
        help="summarise an interventions log written by `cofine plan` (help rate, outside-set choices, expert agreement)",
        description="Reads the JSON Lines log of a person's answers (`cofine plan --interventions LOG`, terminal "
        "or --web) and prints the help rate, how often the person chose outside C(t), and how often they agreed "
        "with the BabyAIBot expert; --run restricts it to one run of the log.",
    )
    p.add_argument("log", metavar="LOG.jsonl", help="interventions log from `cofine plan`")
    p.add_argument(
        "--run", default=None, help="only this run id (printed by `cofine plan`; default: all runs)"
    )
    p.add_argument("--out", metavar="SUMMARY.json", help="also write the summary as JSON")
    p.add_argument("--overwrite", action="store_true", help="replace --out if it exists")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from cofine.io import check_output_file
    from cofine.planner.interventions import format_summary, read_log, summarize_log

    # the log is the only record of a person's answers: an --out that is the log is refused, --overwrite or not
    out = check_output_file(args.out, "--out", args.overwrite, inputs=[args.log]) if args.out else None
    records = read_log(args.log)
    if not records:
        raise CofineError(
            f"interventions log {args.log} is empty; run `cofine plan` with a person helping first"
        )
    summary = summarize_log(records, run=args.run)
    print(f"interventions log: {args.log} ({len(records)} lines; runs: {', '.join(summary['runs'])})")
    print(format_summary(summary))
    if out is not None:
        result = {
            "kind": "cofine-interventions-summary",
            "schema": 1,
            "log": args.log,
            "log_sha256": sha256_file(args.log),
            "run": args.run,
            "summary": summary,
        }
        atomic_write_json(out, result, overwrite=args.overwrite)
        print(f"-> {out}")
    return 0
