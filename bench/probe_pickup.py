"""Is "pick up" in the frozen layers' state at the answer position? A linear probe on an experiment's
cached activations, against what the prompt text alone decides.

An experiment with ``train.lora.top_layers`` (``quick``, ``cpu``) caches h_N, the input of the first adapted
layer, for every prompt of its splits (``RUN/prefix-cache``). This script reads those rows for the train
and val prompts (nothing is run through the model), and fits multinomial logistic regressions on
``train`` that predict the expert's action from

- ``last``: h_N at the answer position (the last token, where the LM head reads the choice), and
- ``mean``: h_N averaged over the prompt's tokens,

then prints their per-action recall on ``val``, each with class-balanced weights and without. With
``--adapter`` (a run's fine-tuned top layers, e.g. ``RUN/runs/ua-l0-s0/adapter``) the features are instead
h_L, the adapted layers' output after the final norm, run here on the cached h_N, and the adapter's own
first choice is printed beside the probes: a probe on h_L that finds "pick up" where the adapter's
option logits miss it says the fine-tuned state holds it and the readout does not use it. Beside
them: the rule the ``focus`` prompt's text decides ("pick up" when a mission object is in front and
nothing is carried), and the share of each action among the expert's steps. A probe that finds
"pick up" where the fine-tuned model misses it says the state holds it and the top layers do not learn to
read it (class frequency, the training budget); a probe that misses it too says the answer position
does not hold it at layer N.

    python bench/probe_pickup.py runs/experiments/quick [--epochs 300] [--seed 0]
    python bench/probe_pickup.py runs/experiments/quick --adapter runs/experiments/quick/runs/ua-l0-s0/adapter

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
from cofine.scoring.layers import pad_hidden, split_of
from cofine.scoring.options import answer_logits
from cofine.scoring.prefix import open_prefix_cache, top_hidden

PICKUP = ACTIONS.index("pick up object")
IN_FRONT = re.compile(r"In front: ([^.]*)\.")
MISSION = re.compile(r"Mission objects: ([^.]*)\.")
CARRYING = re.compile(r"Carrying: ([^.]*)\.")


def features(run: Path, split: str, cfg: dict, loaded, n_split: int, tuned: bool,
             batch: int = 16) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray | None, list]:
    """(last, mean) features (S, H) of every step of ``split``, the expert's actions (S,), the adapter's first
    choices (S,) or None, and the prompts. The features are the cached h_N, or with ``tuned`` h_L of the
    adapted top layers run on it."""
    episodes = split_episodes(run / "data" / f"{split}.jsonl", cfg["style"])
    prompts = [s.prompt for e in episodes for s in e.steps]
    answers = np.array([s.answer for e in episodes for s in e.steps])
    seqs = encode_prompts(loaded.tokenizer, prompts, loaded.answer_prefix)
    cache = open_prefix_cache(loaded, n_split, run / PREFIX_DIR)
    rows = [cache.get(s) for s in seqs]
    missing = sum(r is None for r in rows)
    if missing:
        raise CofineError(f"{missing} of the {len(seqs)} {split} prompts are not in {run / PREFIX_DIR}; let the run's "
                          "data/prefix-train and score/pretrained sub-runs finish first")
    if not tuned:
        last = np.stack([r[-1].float().numpy() for r in rows])  # (S, H)
        mean = np.stack([r.float().mean(0).numpy() for r in rows])  # (S, H)
        return last, mean, answers, None, prompts
    last, mean, first = [None] * len(rows), [None] * len(rows), np.zeros(len(rows), dtype=np.int64)
    order = sorted(range(len(rows)), key=lambda i: rows[i].shape[0])  # similar lengths pad little
    with torch.no_grad():
        for at in range(0, len(order), batch):
            idx = order[at: at + batch]
            hidden, mask = pad_hidden([rows[i] for i in idx], loaded.device)  # (B, T, H), (B, T)
            h = top_hidden(loaded.model, hidden.to(loaded.dtype), mask, n_split)  # (B, T, H) after the final norm
            choice = answer_logits(loaded.model, h, mask, loaded.option_ids).argmax(1)  # (B,)
            for j, i in enumerate(idx):
                n = int(mask[j].sum())
                last[i] = h[j, n - 1].float().numpy()
                mean[i] = h[j, :n].float().mean(0).numpy()
                first[i] = int(choice[j])
    return np.stack(last), np.stack(mean), answers, first, prompts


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
    ap.add_argument("--adapter", type=Path, default=None,
                    help="a fine-tuned top-layer adapter of this run: probe its output h_L instead of h_N")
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
    adapter = str(args.adapter) if args.adapter is not None else None
    loaded = load_model(cfg.get("model") or ExperimentConfig.model, adapter=adapter, dtype=cfg.get("dtype"))
    n_split = split_of(loaded.model, top)
    tuned = adapter is not None
    tr_last, tr_mean, y_tr, _, _ = features(args.run, "train", cfg, loaded, n_split, tuned)
    va_last, va_mean, y_va, va_first, va_prompts = features(args.run, "val", cfg, loaded, n_split, tuned)
    state = f"h_{n_split + top} (output of the adapted layers {n_split}..{n_split + top - 1}, {adapter})" if tuned \
        else f"h_{n_split} (input of layer {n_split} of {n_split + top})"
    name_of = f"h_{n_split + top}" if tuned else f"h_{n_split}"
    print(f"{args.run}: {state}, {len(y_tr)} train / {len(y_va)} val steps, {tr_last.shape[1]} dims")
    head = "| | " + " | ".join(ACTIONS) + " | top-1 |"
    print(head)
    print("|" + "---|" * (NUM_ACTIONS + 2))
    share = np.bincount(y_va, minlength=NUM_ACTIONS) / len(y_va)
    print("| val share of the expert's steps | " + " | ".join(f"{s:6.1%}" for s in share) + " | |")
    if va_first is not None:
        print("| the adapter's own first choice | " + " | ".join(recall(va_first, y_va))
              + f" | {(va_first == y_va).mean():.1%} |")
    for name, (xtr, xva) in {"last": (tr_last, va_last), "mean": (tr_mean, va_mean)}.items():
        mu, sd = xtr.mean(0), xtr.std(0) + 1e-6
        for balanced in (False, True):
            probe = fit_probe((xtr - mu) / sd, y_tr, balanced, args.epochs, args.seed)
            with torch.no_grad():
                pred = probe(torch.from_numpy((xva - mu) / sd)).argmax(1).numpy()
                fit = probe(torch.from_numpy((xtr - mu) / sd)).argmax(1).numpy()
            label = f"probe on {name_of} {name}{', balanced' if balanced else ''} (train top-1 {(fit == y_tr).mean():.1%})"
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
