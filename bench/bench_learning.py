"""Learning curves of fine-tuning recipes: held-out M_cal top-1 and set size against examples and CPU minutes.

Each recipe is a list of dotted ``TrainConfig`` overrides run through ``cofine.training.train`` (the
real loop, nothing re-implemented) on the same generated M_train / M_cal, with δ and the M_cal metrics
recomputed after every epoch (``conformal.K = 1``), so the log of each run is its learning curve. M_cal
is never trained on, so its top-1 per step is a held-out accuracy; the prior (the share of the most
common expert action on M_cal) is printed next to it, because a model of the action prior reaches it.

    python bench/bench_learning.py                                   # the recipes in RECIPES, 270M model
    python bench/bench_learning.py --recipes cpu-recipe --n-train 400 --n-cal 30 --epochs 12 --steps-per-epoch 100 --threads 1
    python bench/bench_learning.py --recipe mine="lora.top_layers=2 optim.lr=3e-3" --model tiny

Prints one table row per (recipe, epoch) and writes ``OUT/learning_curves.png`` and ``OUT/curves.json``.
"""

from __future__ import annotations

import argparse
import json
import os
import shlex
import sys
import time
from pathlib import Path

# name -> (prompt style, overrides); "all-layers" is the recipe the CPU presets used before the CPU recipe,
# "cpu-recipe" the one `quick` and `cpu` use now (docs/training.md "CPU recipe"), "top2" the same on 2 layers
_RECIPE = ["lora.targets=[q_proj,k_proj,v_proj,o_proj,gate_proj,up_proj,down_proj]", "optim.lr=3e-4",
           "optim.batch_size=8", "optim.schedule=cosine", "optim.warmup_steps=20"]
RECIPES: dict[str, tuple[str, list[str]]] = {
    "all-layers": ("compact", ["optim.lr=2e-4", "optim.batch_size=4"]),
    "cpu-recipe": ("focus", ["lora.top_layers=4", *_RECIPE]),
    "top2": ("focus", ["lora.top_layers=2", *_RECIPE]),
}


def data_paths(out: Path, n_train: int, n_cal: int, seed: int) -> dict[str, Path]:
    return {split: out / "data" / f"{split}-{n}-s{seed}.jsonl" for split, n in (("train", n_train), ("cal", n_cal))}


def generate(paths: dict[str, Path], n_train: int, n_cal: int, seed: int) -> None:
    """Write the M_train / M_cal scenarios of ``paths`` that are not on disk yet."""
    from cofine.envs import generate_dataset
    from cofine.io import write_jsonl

    for split, n in (("train", n_train), ("cal", n_cal)):
        if not paths[split].is_file():
            recs, _ = generate_dataset("babyai", split, n, seed=seed, workers=1, progress=False)
            write_jsonl(paths[split], recs)


def recipe_config(style: str, overrides: list[str], args, data: dict[str, Path], out: Path):
    """The TrainConfig of one recipe (a bad override is a CofineError naming the key)."""
    from cofine.training import load_train_config

    return load_train_config(
        None,
        [
            *([f"model.name={args.model}"] if args.model else []),
            f"data.train={data['train']}",
            f"data.cal={data['cal']}",
            f"data.style={style}",
            *([] if any(o.startswith("curriculum") for o in overrides) else ["curriculum=off"]),  # a recipe may set one
            f"optim.epochs={args.epochs}",
            f"optim.steps_per_epoch={args.steps_per_epoch}",
            "conformal.K=1",
            f"optim.seed={args.seed}",
            f"prefix_cache={out / 'prefix-cache'}",
            "progress=false",
            *([f"threads={args.threads}"] if args.threads else []),
            *overrides,
        ],
    )


def run_recipe(name: str, cfg, out: Path) -> list[dict]:
    from cofine.training import train

    run = out / "runs" / name
    t0 = time.perf_counter()
    train(cfg, run, overwrite=run.exists())
    wall = time.perf_counter() - t0
    rows, examples, cpu = [], 0, 0.0
    for rec in (json.loads(line) for line in (run / "log.jsonl").read_text().splitlines() if line.strip()):
        # δ and the M_cal metrics of epoch e are computed before its steps: the model after e − 1 epochs
        cpu += rec.get("cal_seconds", 0.0)
        rows.append(_row(name, rec["epoch"], examples, cpu, rec.get("cal", {}), rec))
        examples += rec["examples"]
        cpu += rec["seconds"]
    final = json.loads((run / "calibration.json").read_text())["cal_metrics"]
    rows.append(_row(name, "final", examples, cpu, final, {}))
    print(f"  ({name}: {wall / 60:.1f} min wall clock with loading and the prefix cache)", flush=True)
    return rows


def _row(name: str, epoch, examples: int, cpu_s: float, cal: dict, rec: dict) -> dict:
    nan = float("nan")
    return {"recipe": name, "epoch": epoch, "examples": examples, "train_min": cpu_s / 60,
            "examples_per_s": rec.get("examples_per_s", nan), "ce": rec.get("ce", nan),
            "top1": cal.get("top1_step_accuracy", nan), "set_size": cal.get("set_size", nan),
            "help": cal.get("help_rate", nan)}


def prior(cal_path: Path) -> float:
    from collections import Counter

    from cofine.io import read_jsonl

    acts = Counter(a for r in read_jsonl(cal_path) for a in r["actions"])
    return max(acts.values()) / sum(acts.values())


def plot(rows: list[dict], path: Path, base: float) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 3, figsize=(14, 4))
    for name in dict.fromkeys(r["recipe"] for r in rows):
        pts = [r for r in rows if r["recipe"] == name]
        axes[0].plot([r["examples"] for r in pts], [r["top1"] for r in pts], marker="o", label=name)
        axes[1].plot([r["train_min"] for r in pts], [r["top1"] for r in pts], marker="o", label=name)
        axes[2].plot([r["examples"] for r in pts], [r["set_size"] for r in pts], marker="o", label=name)
    for ax in axes[:2]:
        ax.axhline(base, color="grey", linestyle="--", label="prior (majority action)")
        ax.set_ylabel("M_cal top-1 per step (held out)")
    axes[0].set_xlabel("training examples seen")
    axes[1].set_xlabel("training CPU minutes (steps + δ)")
    axes[2].set_xlabel("training examples seen")
    axes[2].set_ylabel("M_cal set size at the run's 1−α")
    axes[0].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--recipes", nargs="*", default=list(RECIPES), choices=list(RECIPES),
                   help=f"names from {', '.join(RECIPES)}")
    p.add_argument("--recipe", action="append", default=[], metavar="NAME=OVERRIDES",
                   help="an extra recipe: NAME='key=value key=value' (style via data.style=...)")
    p.add_argument("--model", default=None, help="embedded (default), tiny, HF id or folder")
    p.add_argument("--n-train", type=int, default=200)
    p.add_argument("--n-cal", type=int, default=40)
    p.add_argument("--epochs", type=int, default=6)
    p.add_argument("--steps-per-epoch", type=int, default=50)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--threads", type=int, default=None)
    p.add_argument("--out", type=Path, default=Path("runs/bench-learning"))
    args = p.parse_args()
    recipes = {n: RECIPES[n] for n in args.recipes}
    for spec in args.recipe:
        name, eq, text = spec.partition("=")
        if not name or not eq:
            p.error(f"--recipe {spec!r}: write NAME='key=value ...', e.g. --recipe mine='lora.r=8'")
        recipes[name] = ("compact", shlex.split(text))
    data = data_paths(args.out, args.n_train, args.n_cal, args.seed)
    from cofine.errors import CofineError

    try:  # every recipe's config before any data is generated or any recipe trains
        configs = {n: recipe_config(style, ovr, args, data, args.out) for n, (style, ovr) in recipes.items()}
    except CofineError as e:
        p.error(str(e))
    args.out.mkdir(parents=True, exist_ok=True)
    generate(data, args.n_train, args.n_cal, args.seed)
    base = prior(data["cal"])
    print(f"M_train {args.n_train} / M_cal {args.n_cal} scenarios, {args.epochs} x {args.steps_per_epoch} steps, "
          f"{os.cpu_count()} CPUs, load {os.getloadavg()[0]:.1f}; M_cal prior (majority action) {base:.3f}")
    print(f"{'recipe':14s} {'epoch':>5s} {'examples':>8s} {'min':>6s} {'ex/s':>6s} {'CE':>6s} {'top1':>6s} {'size':>6s} {'help':>6s}")
    rows: list[dict] = []
    for name, cfg in configs.items():
        for r in run_recipe(name, cfg, args.out):
            rows.append(r)
            print(f"{name:14s} {r['epoch']!s:>5s} {r['examples']:8d} {r['train_min']:6.1f} {r['examples_per_s']:6.1f} "
                  f"{r['ce']:6.3f} {r['top1']:6.3f} {r['set_size']:6.3f} {r['help']:6.3f}", flush=True)
    (args.out / "curves.json").write_text(json.dumps({"prior": base, "rows": rows, "argv": sys.argv[1:]}, indent=1))
    plot(rows, args.out / "learning_curves.png", base)
    print(f"wrote {args.out / 'learning_curves.png'} and {args.out / 'curves.json'}")


if __name__ == "__main__":
    main()
