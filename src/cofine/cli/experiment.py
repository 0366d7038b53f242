"""`cofine experiment CONFIG.yaml|PRESET [--out DIR] [key=value ...]`: the paper's §4 in one command."""

from __future__ import annotations

import argparse
import shlex
from pathlib import Path


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "experiment",
        help="run the paper's experiments (Tables 1-4, report, plots) from a config or preset",
        description=(
            "Run the sweep of the paper's section 4: data, the pre-trained model, UA/UI/CoFine fine-tuned "
            "with each seed, calibration at each 1-alpha, Tables 1-4, REPORT.md and plots. Resumable: run the "
            "same command again to reuse finished sub-runs. Presets: configs/experiments/<name>.yaml."
        ),
    )
    p.add_argument(
        "items",
        nargs=argparse.REMAINDER,
        metavar="CONFIG|PRESET [key=value ...]",
        help="experiment YAML file or preset name (smoke, quick, cpu, paper), then dotted overrides, e.g. data.n_val=50",
    )
    p.add_argument("--out", help="run folder (default runs/experiments/<name>)")
    p.add_argument(
        "--plan", action="store_true", help="print the sub-runs and the a-priori time estimate of those --out does not hold yet, run nothing"
    )
    p.add_argument(
        "--measure", action="store_true",
        help="with --plan: time this machine on a few prompts (about a minute) instead of the a-priori row",
    )
    p.set_defaults(func=run, parser=p)


def _split(args: argparse.Namespace) -> None:
    """Options may come after the positionals: re-parse the remainder (argparse stops at the first one)."""
    from cofine.errors import CofineError

    rest = argparse.ArgumentParser(prog="cofine experiment", add_help=False)
    rest.add_argument("--out")
    rest.add_argument("--plan", action="store_true")
    rest.add_argument("--measure", action="store_true")
    rest.add_argument("pos", nargs="*")
    ns, unknown = rest.parse_known_intermixed_args(args.items)
    if any(u in ("-h", "--help") for u in unknown):
        args.parser.print_help()
        raise SystemExit(0)
    if unknown:
        raise CofineError(f"unknown option {unknown[0]}; see cofine experiment --help")
    if not ns.pos:
        raise CofineError(
            "give an experiment config: a YAML file or a preset name (e.g. cofine experiment smoke)"
        )
    args.config, args.overrides = ns.pos[0], ns.pos[1:]
    args.out = ns.out or args.out
    args.plan = ns.plan or args.plan
    args.measure = ns.measure or args.measure
    if args.measure and not args.plan:
        raise CofineError("--measure goes with --plan: it times this machine for the estimate; "
                          "run `cofine experiment NAME --plan --measure`")


def run(args: argparse.Namespace) -> int:
    from cofine.errors import CofineError
    from cofine.experiments import load_experiment_config, plan_subruns, render_table, run_experiment
    from cofine.scoring.models import resolve_model

    _split(args)
    cfg = load_experiment_config(args.config, args.overrides)
    out = Path(args.out) if args.out else Path("runs") / "experiments" / cfg.name
    if args.plan:
        from cofine.experiments.executors import check_runtime
        from cofine.experiments.pipeline import check_out
        from cofine.experiments.stages import RealStages
        from cofine.experiments.sweep import plan_lines

        model, note = resolve_model(cfg.model, cfg.fallback_model)
        subs = plan_subruns(cfg, model)
        check_out(cfg, out, model)  # what the run would refuse, --plan refuses too
        check_runtime(cfg.runtime)
        nodes = None
        if cfg.runtime.backend == "ray":  # the cluster's CPUs and GPUs (this machine's for ray_address null)
            from cofine.experiments.executors import plan_nodes

            nodes = plan_nodes(cfg.runtime.ray_address)
        stages = RealStages(cfg)
        measured = None
        if args.measure:
            if nodes is not None:
                raise CofineError("--measure times this machine; a Ray cluster's plan uses the a-priori rows "
                                  "(drop --measure, or set runtime.backend=local)")
            from cofine.experiments.sweep import A_PRIORI_COSTS, a_priori_row

            measured = stages.measure_costs(subs, A_PRIORI_COSTS[a_priori_row(cfg)])
        print("\n".join(plan_lines(subs, cfg, stages, out, nodes, measured)) + (f" - {note}" if note else ""))
        return 0
    parts = ["cofine", "experiment", args.config, *(["--out", args.out] if args.out else []), *args.overrides]
    command = " ".join(shlex.quote(a) for a in parts)
    results = run_experiment(cfg, out, command=command, estimate=True)
    from cofine.experiments.analysis import Analysis

    print()
    print(render_table("table1", Analysis.from_json(results).tables["table1"], cfg.eval.coverage, cfg.data.n_val))
    print(f"report: {out / 'REPORT.md'}  (all numbers: {out / 'results.json'})")
    return 0
