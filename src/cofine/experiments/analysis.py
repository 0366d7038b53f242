"""From the sweep's scores files to every number of paper §4 (Tables 1–4, curves, per-family, histograms).

Each model is calibrated on its own M_cal scores (Algorithm 1) at each coverage level 1−α and evaluated on
the validation scores of D (Tables 1–3) and of D′ (Table 4) with the §4.1 metrics of ``cofine.conformal``.
Models of one group (same method and λ, different seeds) are then aggregated: mean, spread, relative change
against UA in percent, as the paper prints it. Pure numpy. What it hands on is typed: :class:`Analysis`
(models, ``GroupResult`` per :class:`Group`, ``Table`` of :class:`Row`), serialised to results.json by
``to_json`` and read back by ``Analysis.from_json``.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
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
from cofine.conformal.bootstrap import RESAMPLED, ModelScores, paired_difference_ci
from cofine.conformal.calibration import stack_tables
from cofine.conformal.metrics import top_option
from cofine.experiments.sweep import EXPERT, LABEL_WORDS, Group, Model
from cofine.io import iter_jsonl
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
    "argmax_counts" / "expert_counts": {"val": [steps whose top-ranked / expert option is at 0..K-1]}}.
    """
    header, cal_p, cal_a, _ = _arrays(score_dir / "cal.jsonl")
    evals: dict[str, tuple] = {"val": _arrays(score_dir / "val.jsonl")}
    if (score_dir / "ood.jsonl").is_file():
        evals["ood"] = _arrays(score_dir / "ood.jsonl")
    conformity = true_action_scores(cal_p, cal_a)  # (D,)
    out: dict[str, Any] = {"model": header.get("model"), "adapter": header.get("adapter"), "levels": {}}
    for lvl in sorted(set(levels) | {main_level}):
        cal = calibrate_scores(conformity, round(1.0 - lvl, 10))  # full_sets (k > D) is in the entry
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
    for split, (_, p, a, _) in evals.items():  # a model of the action prior ranks one action first everywhere
        table = stack_tables(p)  # (N, max K), NaN after a step's own K
        width = max(table.shape[1], NUM_ACTIONS)
        # steps whose top-ranked / expert option sits at position 0..width-1 (for BabyAI: the six actions)
        out.setdefault("argmax_counts", {})[split] = np.bincount(top_option(table), minlength=width).tolist()
        out.setdefault("expert_counts", {})[split] = np.bincount(np.concatenate(a).astype(int),
                                                                 minlength=width).tolist()
        sizes = prediction_sets(table, delta).sum(axis=1)  # (N,)
        out.setdefault("set_size_hist", {})[split] = np.bincount(sizes, minlength=width + 1).tolist()
    return out


@dataclass
class Stats:
    """Mean over seeds with its spread: sample std (ddof=1; 0 for one seed) and min/max."""

    mean: float
    std: float
    min: float
    max: float
    n: int
    values: list[float]
    spread: str = "std"  # which of the two the tables print: std | minmax


def stats(values: Sequence[float], spread: str = "std") -> Stats:
    v = np.asarray(values, dtype=np.float64)
    return Stats(float(v.mean()), float(v.std(ddof=1)) if len(v) > 1 else 0.0, float(v.min()), float(v.max()),
                 int(len(v)), [float(x) for x in v], spread)


def rel_change(value: float, base: float) -> float | None:
    """Relative change against UA in percent, (value − base) / base · 100 (None when base = 0)."""
    if base == 0:
        return None if value != 0 else 0.0
    return (value - base) / base * 100.0


@dataclass
class GroupResult:
    """The models of one group aggregated: ``levels[level_key][split][metric]`` and per-family Stats,
    the mean α-curves with their min/max band, and the pooled set-size histogram."""

    group: Group
    models: list[str]
    levels: dict[str, dict[str, Any]]
    curve: dict[str, Any]
    set_size_hist: dict[str, list[int]]

    def cell(self, level: str, split: str) -> dict[str, Any] | None:
        return self.levels.get(level, {}).get(split)

    def full_sets(self, level: str) -> bool:
        return bool(self.levels.get(level, {}).get("full_sets", False))


@dataclass
class Row:
    """One row of Tables 1–4: a group's Stats per metric and its relative change against UA."""

    label: str
    group: Group
    n_seeds: int
    full_sets: bool
    stats: dict[str, Stats]
    rel: dict[str, float | None] | None  # None for UA and the pre-trained model


@dataclass
class Table:
    """Tables 1, 3, 4: ``rows`` at ``coverage_target``; Table 2: one ``blocks`` entry (1−α, rows) per level."""

    split: str
    coverage_target: float | None = None
    rows: list[Row] = field(default_factory=list)
    blocks: list[tuple[float, list[Row]]] = field(default_factory=list)
    differences: dict | None = None  # Table 1: CoFine − UA with a paired bootstrap interval
    # Table 1 with methods.labels beyond the paper's: for each other kind, CoFine − UA on it and each
    # method on it against the same method on the paper's labels, in the form of ``differences``
    comparisons: list[dict] = field(default_factory=list)

    def all_rows(self) -> list[Row]:
        return self.rows + [r for _, rows in self.blocks for r in rows]

    def by_group(self) -> dict[Group, Row]:
        return {r.group: r for r in self.rows}


def aggregate(models: dict[str, dict], groups: dict[Group, list[str]], spread: str) -> dict[Group, GroupResult]:
    """Per group: {level: {split: {metric: Stats, "per_family": {family: {metric: Stats}}}}}, curves, hist."""
    out: dict[Group, GroupResult] = {}
    for g, names in sorted(groups.items(), key=lambda item: item[0].rank):  # table order, also from a file
        model_results = [models[n] for n in names if n in models]
        if model_results:
            out[g] = _aggregate_group(g, names, model_results, spread)
    return out


def _aggregate_group(g: Group, names: list[str], model_results: list[dict], spread: str) -> GroupResult:
    metrics = TABLE_METRICS + EXTRA_METRICS
    levels: dict[str, Any] = {}
    for level in model_results[0]["levels"]:
        levels[level] = {
            "delta": stats([m["levels"][level]["delta"] for m in model_results], spread),
            "full_sets": any(m["levels"][level].get("full_sets", False) for m in model_results),  # k > D: all sets full
        }
        for split in ("val", "ood"):
            if split not in model_results[0]["levels"][level]:
                continue
            res = [m["levels"][level][split] for m in model_results]
            levels[level][split] = {k: stats([r[k] for r in res], spread) for k in metrics}
            levels[level][split]["per_family"] = {
                f: {k: stats([r["per_family"][f][k] for r in res], spread) for k in (*metrics, "n_scenarios")}
                for f in sorted(res[0].get("per_family", {}))
                if all(f in r.get("per_family", {}) for r in res)
            }
    curves = np.asarray([[x["curve"]["val"][m] for m in CURVE_METRICS] for x in model_results])  # (seeds, metrics, grid)
    curve = {
        "coverage_target": model_results[0]["curve"]["coverage_target"],
        **{k: dict(zip(CURVE_METRICS, f(curves, axis=0).tolist(), strict=True))
           for k, f in (("mean", np.mean), ("min", np.min), ("max", np.max))},
        "full_sets": np.any([x["curve"].get("full_sets", []) for x in model_results], axis=0).tolist(),
    }
    hist = {s: np.sum([x["set_size_hist"][s] for x in model_results], axis=0).astype(int).tolist() for s in model_results[0]["set_size_hist"]}
    return GroupResult(g, names, levels, curve, hist)


def full_set_levels(group_results: dict[Group, GroupResult]) -> list[float]:
    """The 1−α points of the α-curve grid where k = ⌈(D+1)(1−α)⌉ > D (every set full); D is shared by
    every model of a run, so the first group that has the flags tells."""
    for a in group_results.values():
        c = a.curve
        if c.get("full_sets"):
            return [x for x, f in zip(c["coverage_target"], c["full_sets"], strict=True) if f]
    return []


def _row(group_results: dict[Group, GroupResult], g: Group, label: str, level: str, split: str, ua: dict) -> Row:
    cell = group_results[g].levels[level][split]
    metrics = TABLE_METRICS + EXTRA_METRICS
    rel = None if g in (Group("ua"), Group("pretrained")) else {k: rel_change(cell[k].mean, ua[k].mean) for k in metrics}
    return Row(label, g, cell["set_size"].n, group_results[g].full_sets(level), {k: cell[k] for k in metrics}, rel)


def build_tables(group_results: dict[Group, GroupResult], coverage: float, table2_levels: Sequence[float],
                 main_lambda: float) -> dict[str, Table]:
    """The four tables of §4 (label, Stats per metric, relative change vs UA)."""
    ua, main, level = Group("ua"), Group("cofine", main_lambda), level_key(coverage)
    ours = f"Ours (λ={main_lambda:g})"

    def rows(spec: list[tuple[Group, str]], lkey: str, split: str) -> list[Row]:
        base = group_results[ua].levels[lkey][split]
        return [_row(group_results, g, label, lkey, split, base) for g, label in spec if g in group_results and group_results[g].cell(lkey, split)]

    kinds = sorted({g.labels for g in group_results} - {EXPERT}, key=lambda k: Group("ua", None, k).rank)
    other = [(Group(g.method, g.lam, k), f"{label}, {LABEL_WORDS[k]}")
             for k in kinds for g, label in ((ua, "UA"), (main, ours))]  # the same methods on another truth
    t1 = [(Group("pretrained"), "Pre-trained"), (ua, "UA"), (Group("ui"), "UI"), (main, ours), *other]
    lambdas = sorted((g for g in group_results if g.method == "cofine" and g.labels == EXPERT),
                     key=lambda g: -(g.lam or 0.0))
    tables = {
        "table1": Table("val", coverage, rows(t1, level, "val")),
        "table2": Table("val", blocks=[(lvl, rows([(ua, "UA"), (main, "Ours")], level_key(lvl), "val"))
                                       for lvl in table2_levels]),
        "table3": Table("val", coverage, rows([(ua, "UA")] + [(g, f"λ={g.lam:g}") for g in lambdas], level, "val")),
    }
    if group_results[ua].cell(level, "ood"):
        tables["table4"] = Table("ood", coverage, rows([(ua, "UA"), (main, ours), *other], level, "ood"))
    return tables


def paired_differences(
    score_dirs_a: Sequence[Path], score_dirs_b: Sequence[Path], coverage: float, n_boot: int = 1000, seed: int = 0,
    resample: Sequence[str] = RESAMPLED,
) -> dict[str, dict]:
    """B − A of Table 1's metrics at 1−α = ``coverage`` with a paired 95 % bootstrap interval over seeds,
    calibration and validation scenarios (``cofine.conformal.bootstrap``); seed s of A pairs with seed s of B.
    Each side is evaluated against the expert actions its own scores files hold, so B may be scored on
    another expert's steps of the same scenarios (``data.expert``)."""
    def load(d: Path) -> tuple[ModelScores, list[np.ndarray], list[np.ndarray]]:
        _, cal_p, cal_a, _ = _arrays(d / "cal.jsonl")
        _, val_p, val_a, _ = _arrays(d / "val.jsonl")
        return ModelScores(cal_p, val_p), cal_a, val_a

    a = [load(d) for d in score_dirs_a]
    b = [load(d) for d in score_dirs_b]
    ci = paired_difference_ci(
        [m for m, _, _ in a], [m for m, _, _ in b], a[0][1], a[0][2], round(1.0 - coverage, 10), n_boot=n_boot,
        seed=seed, resample=resample, cal_actions_b=b[0][1], val_actions_b=b[0][2],
    )
    return {k: v.to_dict() for k, v in ci.items()}


def read_log(path: Path) -> list[dict]:
    """A training run's log.jsonl (one JSON object per line); missing file -> [] (a model without a log)."""
    if not path.is_file():
        return []
    return [rec for _, rec in iter_jsonl(path, fix="delete the run folder to train that model again",
                                         what="training log")]


@dataclass
class Analysis:
    """Everything the tables, plots, verdict and report read: per-model metrics, per-group aggregates
    and the four tables."""

    models: dict[str, dict]
    groups: dict[Group, GroupResult]
    tables: dict[str, Table]

    def to_json(self) -> dict[str, Any]:
        """The ``models``, ``groups`` and ``tables`` entries of results.json."""
        def row(r: Row) -> dict:
            return {**asdict(r), "group": r.group.key}

        def table(t: Table) -> dict:
            if t.blocks:
                return {"split": t.split, "levels": [{"coverage_target": c, "rows": [row(r) for r in rows]}
                                                     for c, rows in t.blocks]}
            d = {"coverage_target": t.coverage_target, "split": t.split, "rows": [row(r) for r in t.rows]}
            d = {**d, "differences": t.differences} if t.differences else d
            return {**d, "comparisons": t.comparisons} if t.comparisons else d

        groups = {g.key: {k: v for k, v in asdict(a).items() if k != "group"} for g, a in self.groups.items()}
        return {"models": self.models, "groups": groups, "tables": {k: table(t) for k, t in self.tables.items()}}

    @classmethod
    def from_json(cls, results: dict) -> Analysis:
        """The inverse of :meth:`to_json`, from a results.json (the README block, a re-rendered report)."""
        def with_stats(d: Any) -> Any:
            if isinstance(d, dict) and "mean" in d and "values" in d:
                return Stats(**d)
            return {k: with_stats(v) for k, v in d.items()} if isinstance(d, dict) else d

        def row(d: dict) -> Row:
            return Row(d["label"], Group.parse(d["group"]), d["n_seeds"], d.get("full_sets", False),
                       {k: Stats(**v) for k, v in d["stats"].items()}, d.get("rel"))

        def table(d: dict) -> Table:
            blocks = [(b["coverage_target"], [row(r) for r in b["rows"]]) for b in d.get("levels", [])]
            return Table(d["split"], d.get("coverage_target"), [row(r) for r in d.get("rows", [])], blocks,
                         d.get("differences"), list(d.get("comparisons", [])))

        groups = {Group.parse(k): GroupResult(Group.parse(k), a["models"], with_stats(a["levels"]), a["curve"],
                                              a["set_size_hist"]) for k, a in results["groups"].items()}
        groups = dict(sorted(groups.items(), key=lambda item: item[0].rank))  # results.json sorts its keys
        return cls(results["models"], groups, {k: table(t) for k, t in results["tables"].items()})


def analyse(cfg, out: Path, models: list[Model]) -> Analysis:
    """Every number of §4 from the scores files of ``models`` in ``out/scores/``."""
    e = cfg.eval
    grid = curve_levels(e.curve_min, e.curve_max, e.curve_step)
    levels = sorted({e.coverage, *e.table2_coverages})
    per_model = {m.name: evaluate_model(out / "scores" / m.name, levels, grid, e.coverage) for m in models}
    groups: dict[Group, list[str]] = {}
    for m in models:
        groups.setdefault(m.group, []).append(m.name)
    group_results = aggregate(per_model, groups, e.spread)
    tables = build_tables(group_results, e.coverage, e.table2_coverages, cfg.methods.main_lambda)
    ua, main = Group("ua"), Group("cofine", cfg.methods.main_lambda)

    def compare(a: Group, b: Group) -> dict | None:
        """B − A with a paired 95 % bootstrap interval; seed s of A with seed s of B."""
        if not (groups.get(a) and groups.get(b)):
            return None
        pairs = list(zip(groups[a], groups[b], strict=True))
        return {"a": a.key, "b": b.key, "seeds": len(pairs),
                "ci": paired_differences([out / "scores" / x for x, _ in pairs],
                                         [out / "scores" / y for _, y in pairs], e.coverage)}

    tables["table1"].differences = compare(ua, main)  # Table 1's CoFine − UA
    for kind in sorted({g.labels for g in groups} - {EXPERT}, key=lambda k: Group("ua", None, k).rank):
        ua_k, main_k = Group("ua", None, kind), Group("cofine", cfg.methods.main_lambda, kind)
        found = [compare(ua_k, main_k), compare(ua, ua_k), compare(main, main_k)]
        tables["table1"].comparisons += [c for c in found if c is not None]
    return Analysis(per_model, group_results, tables)
