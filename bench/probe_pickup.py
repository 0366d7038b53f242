"""Is "pick up" in the frozen layers' state at the answer position? A linear probe on an experiment's
cached activations, against what the prompt text alone decides.

An experiment with ``train.lora.top_layers`` (``quick``, ``cpu``) caches h_N, the input of the first adapted
layer, for every prompt of its splits (``RUN/prefix-cache``). This script reads those rows for the train
and val prompts (nothing is run through the model), and fits multinomial logistic regressions on
``train`` that predict the expert's action from

- ``last``: h_N at the answer position (the last token, where the LM head reads the choice), and
- ``mean``: h_N averaged over the prompt's tokens,

then prints their per-action recall on ``val``, each with class-balanced weights and without. Beside
them: the rule the ``focus`` prompt's text decides ("pick up" when a mission object is in front and
nothing is carried), and the share of each action among the expert's steps. A probe that finds
"pick up" where the fine-tuned model misses it says the state holds it and the top layers do not learn to
read it (class frequency, the training budget); a probe that misses it too says the answer position
does not hold it at layer N.

    python bench/probe_pickup.py runs/experiments/quick [--epochs 300] [--seed 0]

Needs the run's data/prefix-train and score/pretrained sub-runs done (they fill the cache).
"""

from __future__ import annotations

import argparse
import re
import sys
from pathlib import Path

import numpy as np
import torch

from cofine.actions import ACTIONS, NUM_ACTIONS
from cofine.errors import CofineError
from cofine.experiments.config import ExperimentConfig
from cofine.experiments.stages import PREFIX_DIR, split_episodes
from cofine.scoring import encode_prompts, load_model
from cofine.scoring.layers import split_of
from cofine.scoring.prefix import open_prefix_cache

PICKUP = ACTIONS.index("pick up object")
IN_FRONT = re.compile(r"In front: ([^.]*)\.")
MISSION = re.compile(r"Mission objects: ([^.]*)\.")
CARRYING = re.compile(r"Carrying: ([^.]*)\.")


def features(run: Path, split: str, cfg: dict, loaded, n_split: int) -> tuple[np.ndarray, np.ndarray, list, list]:
    """(last, mean) h_N features (S, H) of every step of ``split``, the expert's actions (S,) and prompts."""
    episodes = split_episodes(run / "data" / f"{split}.jsonl", cfg["style"])
    prompts = [s.prompt for e in episodes for s in e.steps]
    answers = np.array([s.answer for e in episodes for s in e.steps])
    seqs = encode_prompts(loaded.tokenizer, prompts, loaded.answer_prefix)
    cache = open_prefix_cache(loaded, n_split, run / PREFIX_DIR)
    missing = sum(cache.get(s) is None for s in seqs)
    if missing:
        raise CofineError(f"{missing} of the {len(seqs)} {split} prompts are not in {run / PREFIX_DIR}; let the run's "
                          "data/prefix-train and score/pretrained sub-runs finish first")
    last = np.stack([cache.get(s)[-1].float().numpy() for s in seqs])  # (S, H)
    mean = np.stack([cache.get(s).float().mean(0).numpy() for s in seqs])  # (S, H)
    return last, mean, answers, prompts


def fit_probe(x: np.ndarray, y: np.ndarray, balanced: bool, epochs: int, seed: int) -> torch.nn.Linear:
    """Multinomial logistic regression (standardised inputs, L2 1e-3, full-batch LBFGS)."""
    torch.manual_seed(seed)
    xt, yt = torch.from_numpy(x), torch.from_numpy(y)
    probe = torch.nn.Linear(x.shape[1], NUM_ACTIONS)
    counts = np.bincount(y, minlength=NUM_ACTIONS).astype(np.float32)
    weight = torch.from_numpy(np.where(counts > 0, counts.sum() / np.maximum(counts, 1) / NUM_ACTIONS, 0.0)
                              .astype(np.float32)) if balanced else None
    opt = torch.optim.LBFGS(probe.parameters(), lr=0.5, max_iter=epochs, line_search_fn="strong_wolfe")

    def closure():
        opt.zero_grad()
        loss = torch.nn.functional.cross_entropy(probe(xt), yt, weight=weight)
        loss = loss + 1e-3 * probe.weight.pow(2).sum()
        loss.backward()
        return loss

    opt.step(closure)
    return probe


def recall(pred: np.ndarray, y: np.ndarray) -> list[str]:
    out = []
    for a in range(NUM_ACTIONS):
        n = int((y == a).sum())
        out.append(f"{(pred[y == a] == a).mean():6.1%}" if n else "     –")
    return out


def text_rule(prompt: str) -> bool:
    """The focus prompt's own answer to "pick up now?": a mission object is in front, nothing is carried."""
    front, mission, carrying = IN_FRONT.search(prompt), MISSION.search(prompt), CARRYING.search(prompt)
    if not (front and mission and carrying) or carrying.group(1) != "nothing":
        return False
    thing = front.group(1).strip()
    return thing not in ("empty", "wall") and thing in mission.group(1) and "door" not in thing


def main(argv: list[str]) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("run", type=Path, help="an experiment folder with lora.top_layers (e.g. runs/experiments/quick)")
    ap.add_argument("--epochs", type=int, default=300, help="LBFGS iterations")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)
    import yaml

    cfg_path = args.run / "config.yaml"
    if not cfg_path.is_file():
        raise CofineError(f"{args.run} holds no experiment (no config.yaml); pass a `cofine experiment` folder")
    cfg = yaml.safe_load(cfg_path.read_text())
    top = (cfg.get("train") or {}).get("lora", {}).get("top_layers")
    if top is None:
        raise CofineError(f"{args.run} was run without train.lora.top_layers, so it caches no activations; "
                          "pass a run of quick or cpu")
    torch.set_num_threads(2)
    loaded = load_model(cfg.get("model") or ExperimentConfig.model, dtype=cfg.get("dtype"))
    n_split = split_of(loaded.model, top)
    tr_last, tr_mean, y_tr, _ = features(args.run, "train", cfg, loaded, n_split)
    va_last, va_mean, y_va, va_prompts = features(args.run, "val", cfg, loaded, n_split)
    print(f"{args.run}: h_{n_split} (input of layer {n_split} of {n_split + top}), {len(y_tr)} train / {len(y_va)} "
          f"val steps, {tr_last.shape[1]} dims")
    head = "| | " + " | ".join(ACTIONS) + " | top-1 |"
    print(head)
    print("|" + "---|" * (NUM_ACTIONS + 2))
    share = np.bincount(y_va, minlength=NUM_ACTIONS) / len(y_va)
    print("| val share of the expert's steps | " + " | ".join(f"{s:6.1%}" for s in share) + " | |")
    for name, (xtr, xva) in {"last": (tr_last, va_last), "mean": (tr_mean, va_mean)}.items():
        mu, sd = xtr.mean(0), xtr.std(0) + 1e-6
        for balanced in (False, True):
            probe = fit_probe((xtr - mu) / sd, y_tr, balanced, args.epochs, args.seed)
            with torch.no_grad():
                pred = probe(torch.from_numpy((xva - mu) / sd)).argmax(1).numpy()
                fit = probe(torch.from_numpy((xtr - mu) / sd)).argmax(1).numpy()
            label = f"probe on h_{n_split} {name}{', balanced' if balanced else ''} (train top-1 {(fit == y_tr).mean():.1%})"
            print(f"| {label} | " + " | ".join(recall(pred, y_va)) + f" | {(pred == y_va).mean():.1%} |")
    rule = np.array([text_rule(p) for p in va_prompts])
    hit = rule & (y_va == PICKUP)
    print(f"\ntext rule 'mission object in front, nothing carried' on val: recall of pick up "
          f"{hit.sum() / max(1, (y_va == PICKUP).sum()):.1%}, precision {hit.sum() / max(1, rule.sum()):.1%} "
          f"({int(rule.sum())} steps fire, {int((y_va == PICKUP).sum())} pick-up steps)")
    return 0


if __name__ == "__main__":
    try:
        sys.exit(main(sys.argv[1:]))
    except CofineError as e:
        print(f"probe_pickup: error: {e}", file=sys.stderr)
        sys.exit(2)
