"""The sweep of paper §4 as an ordered list of sub-runs (data -> train -> score), same data for all.

Sub-runs (each resumable, each with its own done-marker):
  data/<split>        train, cal, val from D (babyai) and ood = val from D′ (minicity)   (§4.1, §4.4);
                      cal_train = the first n_cal_train of cal, for δ inside fine-tuning (optional)
  train/<model>       UA, UI and CoFine(λ) fine-tuned with each seed (Algorithm 2)
  score/<model>       g(·|ℓ) of a model on cal, val and ood (the pre-trained model too)
Model names follow ``<method>-l<λ>-s<seed>`` (``pretrained`` for the base model).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from cofine.experiments.config import ExperimentConfig, train_value

DATA_SPLITS = ("train", "cal", "val", "ood")
SCORED_SPLITS = ("cal", "val", "ood")
STEPS_PER_SCENARIO = 8.5  # rough mean horizon, only for the ETA before anything ran


@dataclass
class SubRun:
    """One resumable unit of the sweep; ``spec`` is everything its output depends on."""

    kind: str  # data | train | score
    name: str
    spec: dict[str, Any]
    deps: tuple[str, ...] = ()
    est_s: float = 1.0  # a-priori cost estimate in seconds (rescaled by measured speed for the ETA)
    meta: dict[str, Any] = field(default_factory=dict)

    @property
    def key(self) -> str:
        return f"{self.kind}/{self.name}"


def _fmt_lambda(lam: float) -> str:
    return f"{lam:g}"


def model_name(method: str, lam: float | None, seed: int | None) -> str:
    """``pretrained``, ``ua-l0-s0``, ``ui-l1-s0`` (``ui-s0`` when λ is the default), ``cofine-l0.1-s0``."""
    if method == "pretrained":
        return "pretrained"
    if method == "ua":
        return f"ua-l0-s{seed}"
    lam_part = "" if lam is None else f"-l{_fmt_lambda(lam)}"
    return f"{method}{lam_part}-s{seed}"


def warm_name(seed: int) -> str:
    """The shared cross-entropy warm start of one seed (``warm_start.enabled``)."""
    return f"warm-s{seed}"


def group_name(method: str, lam: float | None) -> str:
    """Models of one group differ only in their seed: ``pretrained``, ``ua``, ``ui``, ``cofine-l0.1``."""
    if method in ("pretrained", "ua", "ui"):
        return method
    return f"{method}-l{_fmt_lambda(lam if lam is not None else 0.0)}"


def trained_models(cfg: ExperimentConfig) -> list[dict[str, Any]]:
    """Every fine-tuned model of the sweep: dicts with method, lambda, seed, name, group."""
    m = cfg.methods
    out: list[dict[str, Any]] = []

    def add(method: str, lam: float | None, seeds: list[int]) -> None:
        for s in seeds:
            out.append(
                {
                    "method": method,
                    "lambda": lam,
                    "seed": s,
                    "name": model_name(method, lam, s),
                    "group": group_name(method, lam),
                }
            )

    add("ua", 0.0, m.seeds)
    if m.ui:
        add("ui", m.ui_lambda, m.seeds)
    for lam in m.cofine_lambdas:
        seeds = m.seeds if lam == m.main_lambda or m.ablation_seeds is None else m.ablation_seeds
        add("cofine", lam, seeds)
    return out


def _splits(cfg: ExperimentConfig) -> list[str]:
    return [s for s in SCORED_SPLITS if s != "ood" or cfg.data.n_ood > 0]


def _data_spec(cfg: ExperimentConfig, split: str) -> dict[str, Any]:
    d = cfg.data
    n = {"train": d.n_train, "cal": d.n_cal, "val": d.n_val, "ood": d.n_ood}[split]
    return {
        "distribution": "minicity" if split == "ood" else "babyai",
        "split": "val" if split == "ood" else split,
        "n": n,
        "seed": d.seed,
        "families": d.families,
        "horizon_cap": d.horizon_cap,
    }


def plan_subruns(
    cfg: ExperimentConfig,
    model: str | None,
    speed: dict[str, float] | None = None,
    train_steps: Callable[[dict], tuple[int, int]] | None = None,
) -> list[SubRun]:
    """All sub-runs in dependency order. ``model`` is the resolved base model to load.

    ``speed`` = {"score_prompt_s", "train_step_s", "data_scenario_s"} and ``train_steps(spec)`` =
    (optimizer steps, δ recalibrations) of a training spec; both only feed the a-priori ETA.
    """
    sp = {"score_prompt_s": 0.08, "train_step_s": 1.9, "data_scenario_s": 0.05, **(speed or {})}
    splits = _splits(cfg)
    base = {"model": model, "dtype": cfg.dtype, "style": cfg.style}
    subs: list[SubRun] = []
    for split in DATA_SPLITS:
        spec = _data_spec(cfg, split)
        if spec["n"] > 0:
            subs.append(SubRun("data", split, spec, (), spec["n"] * sp["data_scenario_s"]))
    cal_for_training = "cal"
    if cfg.data.n_cal_train is not None and cfg.data.n_cal_train < cfg.data.n_cal:
        cal_for_training = "cal_train"
        spec = {"subset_of": "cal", "n": cfg.data.n_cal_train}
        subs.append(SubRun("data", "cal_train", spec, ("data/cal",), 0.1))
    n_cal_train = cfg.data.n_cal_train or cfg.data.n_cal
    data_keys = tuple(f"data/{s}" for s in ("cal", "val", "ood") if s in splits)
    n_prompts = STEPS_PER_SCENARIO * sum(_data_spec(cfg, s)["n"] for s in splits)
    score_s = n_prompts * sp["score_prompt_s"]
    if cfg.methods.pretrained:
        spec = {**base, "adapter": None, "splits": splits}
        subs.append(
            SubRun(
                "score",
                "pretrained",
                spec,
                data_keys,
                score_s,
                {"method": "pretrained", "group": "pretrained"},
            )
        )
    alpha = round(1.0 - cfg.eval.coverage, 10)
    train_deps: tuple[str, ...] = ("data/train", f"data/{cal_for_training}")
    top_layers = train_value(cfg, "lora.top_layers")
    if top_layers is not None:  # h_N of every training prompt once, before any training run needs it
        spec = {**base, "prefix_of": "train", "top_layers": top_layers}
        n_train = STEPS_PER_SCENARIO * cfg.data.n_train
        subs.append(SubRun("data", "prefix-train", spec, ("data/train",), n_train * sp["score_prompt_s"]))
        train_deps = (*train_deps, "data/prefix-train")

    def estimate(tspec: dict) -> float:
        steps, recal = train_steps(tspec) if train_steps else (100, 1)
        # + δ on M_cal with the current model (Alg. 2 lines 2 and 5), once per K epochs
        # (+1: the final δ of the trained model)
        return steps * sp["train_step_s"] + (recal + 1) * STEPS_PER_SCENARIO * n_cal_train * sp["score_prompt_s"]

    common = {**base, "alpha": alpha, "cal": cal_for_training, "train": cfg.train}
    warm = cfg.warm_start.enabled
    if warm:  # one cross-entropy warm start per seed; every model of that seed forks from it
        for seed in sorted({tm["seed"] for tm in trained_models(cfg)}):
            wspec = {**common, "method": "ua", "lambda": 0.0, "seed": seed, "train_extra": cfg.warm_start.train}
            meta = {"method": "warm", "lambda": 0.0, "seed": seed, "group": "warm"}
            subs.append(SubRun("train", warm_name(seed), wspec, train_deps, estimate(wspec), meta))
    for tm in trained_models(cfg):
        tspec = {**common, "method": tm["method"], "lambda": tm["lambda"], "seed": tm["seed"]}
        deps = train_deps
        if warm:
            tspec["init"] = f"runs/{warm_name(tm['seed'])}/adapter"
            deps = (*train_deps, f"train/{warm_name(tm['seed'])}")
        meta = {k: tm[k] for k in ("method", "lambda", "seed", "group")}
        subs.append(SubRun("train", tm["name"], tspec, deps, estimate(tspec), meta))
        sspec = {**base, "adapter": f"runs/{tm['name']}/adapter", "splits": splits}
        subs.append(SubRun("score", tm["name"], sspec, (f"train/{tm['name']}", *data_keys), score_s, meta))
    return subs
