"""`cofine train`: LoRA fine-tuning with the CoFine loss or the UA / UI baselines (Algorithm 2)."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from cofine.errors import CofineError

# flag -> dotted config key (flags are shorthands; explicit key=value overrides are applied after them)
FLAG_KEYS = {
    "method": "method.name",
    "lam": "method.lam",
    "train": "data.train",
    "cal": "data.cal",
    "model": "model.name",
    "style": "data.style",
    "epochs": "optim.epochs",
    "steps_per_epoch": "optim.steps_per_epoch",
    "seed": "optim.seed",
    "alpha": "conformal.alpha",
    "device": "model.device",
    "dtype": "model.dtype",
    "threads": "threads",
}


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "train",
        help="fine-tune the planner LLM with LoRA (CoFine, UA or UI loss)",
        description="Algorithm 2: LoRA fine-tuning; δ from Algorithm 1 on M_cal every K epochs. "
        "Positional arguments: an optional CONFIG.yaml followed by dotted key=value overrides "
        "(e.g. optim.lr=1e-4 curriculum=off).",
    )
    p.add_argument("items", nargs="*", metavar="[CONFIG.yaml] [key=value ...]")
    p.add_argument("--method", choices=["ua", "cofine", "ui"], help="loss: ua (λ = 0), cofine (eq. 3), ui (ConfTr)")
    p.add_argument("--lambda", dest="lam", type=float, metavar="L", help="λ of eq. 3 / ConfTr (default 0.1)")
    p.add_argument(
        "--train", "--episodes", dest="train", metavar="TRAIN.jsonl",
        help="M_train: an episodes file (docs/contracts.md, 'Episodes') or a BabyAI dataset (cofine data generate)",
    )
    p.add_argument("--cal", metavar="CAL.jsonl", help="M_cal used for δ (Algorithm 1): episodes or a BabyAI dataset")
    p.add_argument("--out", required=True, metavar="RUN_DIR", help="run directory to create (or resume)")
    p.add_argument("--model", help="base model: embedded (default), tiny[:SEED], a HF id or a local folder")
    p.add_argument("--style", help="prompt style (paper, compact)")
    p.add_argument("--epochs", type=int)
    p.add_argument("--steps-per-epoch", type=int, dest="steps_per_epoch", help="mini-batches per epoch")
    p.add_argument("--seed", type=int)
    p.add_argument("--alpha", type=float, help="1 − coverage level (default 0.05)")
    p.add_argument("--device", help="auto, cpu, cuda, cuda:N")
    p.add_argument("--dtype", choices=["auto", "bf16", "fp32"])
    p.add_argument("--threads", type=int, help="torch CPU threads (default: torch's choice)")
    p.add_argument("--resume", action="store_true", help="continue the run in RUN_DIR from its last checkpoint")
    p.add_argument("--overwrite", action="store_true", help="replace the run in RUN_DIR")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=run)


def split_items(items: list[str]) -> tuple[str | None, list[str]]:
    """(config path or None, overrides): only the first item may be a config file."""
    config = None
    overrides = []
    for i, item in enumerate(items):
        if "=" in item:
            overrides.append(item)
        elif i == 0:
            config = item
        else:
            raise CofineError(f"unexpected argument {item!r}; give at most one CONFIG.yaml first, then key=value overrides")
    return config, overrides


def flag_overrides(args: argparse.Namespace) -> list[str]:
    out = []
    for attr, key in FLAG_KEYS.items():
        value = getattr(args, attr)
        if value is not None:
            out.append(f"{key}={json.dumps(value)}")  # JSON is YAML: strings stay strings
    if args.no_progress:
        out.append("progress=false")
    return out


def run(args: argparse.Namespace) -> int:
    from cofine.conformal import read_calibration
    from cofine.training import load_train_config, train

    if args.resume and args.overwrite:
        raise CofineError("--resume and --overwrite exclude each other; pick one")
    config, overrides = split_items(args.items)
    cfg = load_train_config(config, flag_overrides(args) + overrides)
    run_dir = train(cfg, Path(args.out), resume=args.resume, overwrite=args.overwrite)
    from accelerate import PartialState

    if not PartialState().is_main_process:
        return 0
    _, cal = read_calibration(run_dir / "calibration.json")
    m = cal.get("cal_metrics", {})
    print(
        f"cofine train: {cfg.method.name} (λ={cfg.method.lam:g}) finished in {run_dir}\n"
        f"  final δ = {cal['delta']:.4f} at 1-α = {1 - cal['alpha']:g} on M_cal (D = {cal['n']}): "
        f"set size {m.get('set_size', float('nan')):.3f}, help rate {m.get('help_rate', float('nan')):.1%}, "
        f"top-1 {m.get('top1_step_accuracy', float('nan')):.1%}\n"
        f"  adapter: {run_dir / 'adapter'}  (cofine score VAL.jsonl --adapter {run_dir / 'adapter'} ...)"
    )
    return 0
