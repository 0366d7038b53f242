"""From the sweep's scores files to every number of paper §4 (Tables 1–4, curves, per-family, histograms).

Each model is calibrated on its own M_cal scores (Algorithm 1) at each coverage level 1−α and evaluated on
the validation scores of D (Tables 1–3) and of D′ (Table 4) with the §4.1 metrics of ``cofine.conformal``.
Models of one group (same method and λ, different seeds) are then aggregated: mean, spread, relative change
against UA in percent, as the paper prints it. Pure numpy.
"""

from __future__ import annotations

import json
import warnings
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from cofine.actions import NUM_ACTIONS
from cofine.conformal import (
    calibrate_scores,
    evaluate_sets,
    prediction_sets,
    sweep_alphas,
    true_action_scores,
)
from cofine.scores_file import as_arrays, read_scores

TABLE_METRICS = ("set_size", "help_rate", "coverage", "verification_rate")
EXTRA_METRICS = ("top1_step_accuracy", "autonomous_success_rate", "empty_step_rate")
CURVE_METRICS = ("help_rate", "set_size", "coverage", "verification_rate")


def level_key(level: float) -> str:
    """Dictionary key of a coverage level 1−α, e.g. 0.95 -> "0.95"."""
    return f"{round(level, 6):g}"


def curve_levels(lo: float, hi: float, step: float) -> list[float]:
    n = int(np.floor((hi - lo) / step + 1e-9)) + 1
    return [round(lo + i * step, 6) for i in range(n)]


def _arrays(path: Path) -> tuple[dict, list[np.ndarray], list[np.ndarray], list[str]]:
    header, recs = read_scores(path)
    probs, acts, fams = as_arrays(recs)
    return header, probs, acts, fams


def evaluate_model(
    score_dir: Path, levels: Sequence[float], grid: Sequence[float], main_level: float
) -> dict:
    """All metrics of one model from ``score_dir/{cal,val[,ood]}.jsonl``.

    Returns {"model", "adapter", "levels": {"0.95": {calibration fields, "val": metrics, "ood": metrics}},
    "curve": {"coverage_target": grid, "val": {metric: [...]}, "full_sets": [k > D, ...]}, "set_size_hist": {"val": [count of |C|=0..6]},
    "argmax_counts" / "expert_counts": {"val": [steps whose top-ranked / expert action is 0..5]}}.
    """
    header, cal_p, cal_a, _ = _arrays(score_dir / "cal.jsonl")
    evals: dict[str, tuple] = {"val": _arrays(score_dir / "val.jsonl")}
    if (score_dir / "ood.jsonl").is_file():
        evals["ood"] = _arrays(score_dir / "ood.jsonl")
    conformity = true_action_scores(cal_p, cal_a)  # (D,)
    out: dict[str, Any] = {"model": header.get("model"), "adapter": header.get("adapter"), "levels": {}}
    for lvl in sorted(set(levels) | {main_level}):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # full_sets is recorded in the entry
            cal = calibrate_scores(conformity, round(1.0 - lvl, 10))
        entry: dict[str, Any] = {**cal.to_dict(), "coverage_target": lvl}
        for split, (_, p, a, f) in evals.items():
            entry[split] = evaluate_sets(p, a, cal.delta, f)
        out["levels"][level_key(lvl)] = entry
    _, vp, va, _ = evals["val"]
    rows = sweep_alphas(cal_p, cal_a, vp, va, [round(1.0 - g, 10) for g in grid])
    out["curve"] = {
        "coverage_target": [float(g) for g in grid],
        "val": {m: [float(r[m]) for r in rows] for m in CURVE_METRICS},
        "full_sets": [bool(r["full_sets"]) for r in rows],  # k > D: q̂ = +∞, every set is all options
    }
    delta = out["levels"][level_key(main_level)]["delta"]
    # which action the model ranks first, and which the expert took, over all steps (a model of the
    # action prior picks one action everywhere)
    out["argmax_counts"] = {
        split: np.bincount(np.concatenate(p).argmax(axis=1), minlength=NUM_ACTIONS).astype(int).tolist()
        for split, (_, p, _, _) in evals.items()
    }
    out["expert_counts"] = {
        split: np.bincount(np.concatenate(a), minlength=NUM_ACTIONS).astype(int).tolist()
        for split, (_, _, a, _) in evals.items()
    }
    out["set_size_hist"] = {
        split: np.bincount(prediction_sets(np.concatenate(p), delta).sum(axis=1), minlength=NUM_ACTIONS + 1)
        .astype(int)
        .tolist()
        for split, (_, p, _, _) in evals.items()
    }
    return out


def stats(values: Sequence[float], spread: str = "std") -> dict:
    """Mean over seeds with its spread: sample std (ddof=1; 0 for one seed) and min/max."""
    v = np.asarray(values, dtype=np.float64)
    return {
        "mean": float(v.mean()),
        "std": float(v.std(ddof=1)) if len(v) > 1 else 0.0,
        "min": float(v.min()),
        "max": float(v.max()),
        "n": int(len(v)),
        "values": [float(x) for x in v],
        "spread": spread,
    }


def rel_change(value: float, base: float) -> float | None:
    """Relative change against UA in percent, (value − base) / base · 100 (None when base = 0)."""
    if base == 0:
        return None if value != 0 else 0.0
    return (value - base) / base * 100.0


def aggregate(models: dict[str, dict], groups: dict[str, list[str]], spread: str) -> dict:
    """{group: {level: {split: {metric: stats}}}} plus per-family stats and mean curves."""
    out: dict[str, Any] = {}
    for g, names in groups.items():
        ms = [models[n] for n in names if n in models]
        if not ms:
            continue
        levels: dict[str, Any] = {}
        for lk in ms[0]["levels"]:
            levels[lk] = {
                "delta": stats([m["levels"][lk]["delta"] for m in ms], spread),
                "full_sets": any(m["levels"][lk].get("full_sets", False) for m in ms),  # k > D: all sets full
            }
            for split in ("val", "ood"):
                if split not in ms[0]["levels"][lk]:
                    continue
                res = [m["levels"][lk][split] for m in ms]
                levels[lk][split] = {
                    k: stats([r[k] for r in res], spread) for k in TABLE_METRICS + EXTRA_METRICS
                }
                fams = sorted(res[0].get("per_family", {}))
                levels[lk][split]["per_family"] = {
                    f: {
                        k: stats([r["per_family"][f][k] for r in res], spread)
                        for k in TABLE_METRICS + EXTRA_METRICS + ("n_scenarios",)
                    }
                    for f in fams
                    if all(f in r.get("per_family", {}) for r in res)
                }
        curves = {m: np.mean([x["curve"]["val"][m] for x in ms], axis=0).tolist() for m in CURVE_METRICS}
        curves_lo = {m: np.min([x["curve"]["val"][m] for x in ms], axis=0).tolist() for m in CURVE_METRICS}
        curves_hi = {m: np.max([x["curve"]["val"][m] for x in ms], axis=0).tolist() for m in CURVE_METRICS}
        hist = {
            s: np.sum([x["set_size_hist"][s] for x in ms], axis=0).astype(int).tolist()
            for s in ms[0]["set_size_hist"]
        }
        out[g] = {
            "models": names,
            "levels": levels,
            "curve": {
                "coverage_target": ms[0]["curve"]["coverage_target"],
                "mean": curves,
                "min": curves_lo,
                "max": curves_hi,
                "full_sets": np.any([x["curve"].get("full_sets", []) for x in ms], axis=0).tolist(),
            },
            "set_size_hist": hist,
        }
    return out


def full_set_levels(agg: dict) -> list[float]:
    """The 1−α points of the α-curve grid where k = ⌈(D+1)(1−α)⌉ > D (every set full); D is shared by
    every model of a run, so the first group that has the flags tells."""
    for a in agg.values():
        c = a["curve"]
        if c.get("full_sets"):
            return [x for x, f in zip(c["coverage_target"], c["full_sets"], strict=True) if f]
    return []


def _row(agg: dict, group: str, label: str, lk: str, split: str, ua: dict | None) -> dict:
    cell = agg[group]["levels"][lk][split]
    row = {"label": label, "group": group, "n_seeds": cell["set_size"]["n"]}
    row["full_sets"] = bool(agg[group]["levels"][lk].get("full_sets", False))
    row["stats"] = {k: cell[k] for k in TABLE_METRICS + EXTRA_METRICS}
    row["rel"] = (
        {k: rel_change(cell[k]["mean"], ua[k]["mean"]) for k in TABLE_METRICS + EXTRA_METRICS}
        if ua is not None and group not in ("ua", "pretrained")
        else None
    )
    return row


def build_tables(agg: dict, coverage: float, table2_levels: Sequence[float], main_lambda: float) -> dict:
    """The four tables of §4 as row dicts (label, stats per metric, relative change vs UA)."""
    main = f"cofine-l{main_lambda:g}"
    lk = level_key(coverage)
    ours = f"Ours (λ={main_lambda:g})"

    def rows(spec: list[tuple[str, str]], lkey: str, split: str) -> list[dict]:
        ua = agg["ua"]["levels"][lkey][split]
        return [
            _row(agg, g, label, lkey, split, ua)
            for g, label in spec
            if g in agg and split in agg[g]["levels"].get(lkey, {})
        ]

    t1 = [("pretrained", "Pre-trained"), ("ua", "UA"), ("ui", "UI"), (main, ours)]
    lambdas = sorted((float(g.split("-l", 1)[1]) for g in agg if g.startswith("cofine-l")), reverse=True)
    t3 = [("ua", "UA")] + [(f"cofine-l{lam:g}", f"λ={lam:g}") for lam in lambdas]
    tables: dict[str, Any] = {
        "table1": {"coverage_target": coverage, "split": "val", "rows": rows(t1, lk, "val")},
        "table2": {
            "split": "val",
            "levels": [
                {"coverage_target": lvl, "rows": rows([("ua", "UA"), (main, "Ours")], level_key(lvl), "val")}
                for lvl in table2_levels
            ],
        },
        "table3": {"coverage_target": coverage, "split": "val", "rows": rows(t3, lk, "val")},
    }
    if "ood" in agg["ua"]["levels"][lk]:
        tables["table4"] = {
            "coverage_target": coverage,
            "split": "ood",
            "rows": rows([("ua", "UA"), (main, ours)], lk, "ood"),
        }
    return tables


def paired_differences(
    score_dirs_a: Sequence[Path], score_dirs_b: Sequence[Path], coverage: float, n_boot: int = 1000, seed: int = 0
) -> dict[str, dict]:
    """B − A of Table 1's metrics at 1−α = ``coverage`` with a paired 95 % bootstrap interval over seeds,
    calibration and validation scenarios (``cofine.conformal.bootstrap``); seed s of A pairs with seed s of B."""
    from cofine.conformal.bootstrap import ModelScores, paired_difference_ci

    def load(d: Path) -> tuple[ModelScores, list[np.ndarray], list[np.ndarray]]:
        _, cal_p, cal_a, _ = _arrays(d / "cal.jsonl")
        _, val_p, val_a, _ = _arrays(d / "val.jsonl")
        return ModelScores(cal_p, val_p), cal_a, val_a

    a = [load(d) for d in score_dirs_a]
    b = [load(d) for d in score_dirs_b]
    cal_a, val_a = a[0][1], a[0][2]
    ci = paired_difference_ci(
        [m for m, _, _ in a], [m for m, _, _ in b], cal_a, val_a, round(1.0 - coverage, 10), n_boot=n_boot, seed=seed
    )
    return {k: v.to_dict() for k, v in ci.items()}


def read_log(path: Path) -> list[dict]:
    """A training run's log.jsonl (one JSON object per line); missing file -> []."""
    if not path.is_file():
        return []
    out = []
    for line in path.read_text(encoding="utf-8").splitlines():
        if line.strip():
            try:
                out.append(json.loads(line))
            except json.JSONDecodeError:
                continue  # a line cut by a kill; the training layer rewrites on resume
    return out
