"""Experiment configs (paper §4): dataclasses, presets, model resolution and config comparison.

An experiment is one YAML file (or a preset name from ``configs/experiments/``) loaded through
``cofine.config.load_config``: defaults <- YAML <- dotted ``key=value`` overrides. Unknown keys and
wrong types are errors. Everything except the ``runtime`` section defines the results, so an output
folder can only be resumed with the same values for those keys.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from cofine.actions import DEFAULT_EXPERT, LABEL_KINDS, PAPER_LABELS
from cofine.config import get_dotted, load_config, merge_dicts, to_dict
from cofine.errors import CofineError

DATA_DISTRIBUTIONS = ("babyai", "textworld")  # data.distribution: the domain of every split
RUNTIME_BACKENDS = ("local", "ray")  # runtime.backend: where the sweep's sub-runs run
PRESET_DIR_ENV = "COFINE_PRESETS"  # override the preset folder (tests, installed copies)


@dataclass
class DataSection:
    """Scenario counts per split (§4.1: 4,000 train / 400 cal / 400 val from D, 80 val from D′)."""

    seed: int = 0
    # babyai: D (babyai) and D′ (minicity) scenarios; textworld: TextWorld games as episodes (their ood
    # split: larger games), a domain the paper did not test (cofine.textworld)
    distribution: str = "babyai"
    n_train: int = 4000
    n_cal: int = 400
    n_val: int = 400
    n_ood: int = 80
    families: list[str] | None = None  # babyai: mission families; textworld: challenges
    horizon_cap: int = 64
    # M_cal scenarios used for δ *inside* fine-tuning (Alg. 2 lines 2, 5): the first n of M_cal (families
    # interleaved); null = all of M_cal (the paper). Tables always calibrate on all of M_cal.
    n_cal_train: int | None = None
    # babyai: whose actions the scenarios follow and label: "bot" (minigrid's BabyAIBot, the paper's
    # expert) or "optimal" (the exact shortest-plan expert, cofine.envs.optimal); both record O(t)
    expert: str = DEFAULT_EXPERT


@dataclass
class MethodsSection:
    """Which models are trained (§4.1 "Baselines"): pre-trained, UA, UI, CoFine for each λ."""

    pretrained: bool = True
    ua: bool = True
    ui: bool = True
    ui_lambda: float | None = None  # ConfTr size-penalty weight; null = the training layer's default
    cofine_lambdas: list[float] = field(default_factory=lambda: [0.1, 0.3, 0.5])
    main_lambda: float = 0.1  # the λ of Tables 1, 2 and 4
    seeds: list[int] = field(default_factory=lambda: [0, 1, 2])
    ablation_seeds: list[int] | None = None  # seeds for the Table 3 λ other than main_lambda; null = seeds
    # the truth each model is trained on (TrainConfig.labels): "expert" (the paper) and/or "optimal_set"
    # (O(t), babyai); a kind besides "expert" trains UA and CoFine at main_lambda again, for every seed
    labels: list[str] = field(default_factory=lambda: [PAPER_LABELS])


@dataclass
class EvalSection:
    """Coverage levels 1−α (Tables 1–4) and the fine grid for the α-curves."""

    coverage: float = 0.95  # fine-tuning and Tables 1, 3, 4
    table2_coverages: list[float] = field(default_factory=lambda: [0.85, 0.90, 0.96])
    curve_min: float = 0.80
    curve_max: float = 0.99
    curve_step: float = 0.005
    spread: str = "std"  # std (sample std over seeds) | minmax


@dataclass
class RuntimeSection:
    """How, not what: these keys may change between resumes of one output folder."""

    workers: int = 2  # processes for scenario generation
    parallel: int = 1  # sub-runs run at a time, each in its own process (2 on a 2-core CPU: cores stay busy)
    score_batch_size: int = 16
    device: str | None = None
    threads: int | None = None  # torch threads per process; null = torch's default, or cores / parallel
    progress: bool = True
    # local: this machine, ``parallel`` sub-runs at a time (one GPU each where it has several);
    # ray: each sub-run one Ray task, placed by the cluster's free CPUs and GPUs (docs/cluster.md)
    backend: str = "local"
    # ray only: null = start a Ray on this machine for the run; "auto" = join the cluster this node is
    # part of; "ray://HOST:PORT" = a remote cluster through Ray Client
    ray_address: str | None = None
    max_retries: int = 3  # a sub-run that fails other than with a CofineError (a lost node) is run again
    # local, parallel > 1 on CUDA: allow more GPU-using workers than GPUs (they then share GPUs)
    share_gpus: bool = False


@dataclass
class WarmStartSection:
    """One cross-entropy (UA) run per seed from which every method of that seed branches with equal steps
    (one reading of Appendix B's "introduce the CP loss in phases"): the CPU budget is spent on
    learning the scenes once per seed instead of once per model. Off = every model starts from the base
    (the paper). ``train`` overrides ``TrainConfig`` for the warm-start runs, on top of the top-level ``train``."""

    enabled: bool = False
    train: dict[str, Any] = field(default_factory=dict)


@dataclass
class ExperimentConfig:
    """The whole sweep of §4; ``train`` holds overrides of ``cofine.training.TrainConfig`` for every run."""

    name: str = "experiment"
    model: str | None = None  # None/"embedded" = Gemma 3 270M; "tiny"; a Hugging Face id or a local path
    fallback_model: str | None = None  # used when ``model`` is neither a local path nor in the HF cache
    dtype: str | None = None
    # every forward (pre-trained scoring, the frozen prefix, δ, fine-tuned scoring) runs a batch's shared
    # first tokens once (cofine.scoring.shared): fewer tokens, equal to the plain path up to fp32 rounding
    share_prefix: bool = False
    style: str = "paper"
    data: DataSection = field(default_factory=DataSection)
    methods: MethodsSection = field(default_factory=MethodsSection)
    eval: EvalSection = field(default_factory=EvalSection)
    train: dict[str, Any] = field(default_factory=dict)
    warm_start: WarmStartSection = field(default_factory=WarmStartSection)
    runtime: RuntimeSection = field(default_factory=RuntimeSection)


def train_value(cfg: ExperimentConfig, key: str) -> Any:
    """The value of a dotted ``TrainConfig`` key in ``cfg.train`` (nested or given dotted), None if unset."""
    return get_dotted(cfg.train, key)


def preset_dir() -> Path:
    """``configs/experiments`` of the source tree (or ``$COFINE_PRESETS``)."""
    import os

    env = os.environ.get(PRESET_DIR_ENV)
    if env:
        return Path(env)
    return Path(__file__).resolve().parents[3] / "configs" / "experiments"


def presets() -> list[str]:
    d = preset_dir()
    return sorted(p.stem for p in d.glob("*.yaml")) if d.is_dir() else []


def resolve_config_path(name_or_path: str) -> Path:
    """A YAML path, or a preset name -> ``configs/experiments/<name>.yaml``; unknown -> CofineError."""
    p = Path(name_or_path)
    if p.suffix in (".yaml", ".yml") or p.is_file() or "/" in name_or_path:
        if not p.is_file():
            raise CofineError(f"experiment config {p} does not exist; give a YAML file or a preset name")
        return p
    cand = preset_dir() / f"{name_or_path}.yaml"
    if not cand.is_file():
        names = ", ".join(presets()) or "(none found in configs/experiments)"
        raise CofineError(f"unknown experiment preset '{name_or_path}'; presets: {names}")
    return cand


def _validate(cfg: ExperimentConfig) -> ExperimentConfig:
    e, m, d = cfg.eval, cfg.methods, cfg.data
    for lvl in [e.coverage, *e.table2_coverages, e.curve_min, e.curve_max]:
        if not 0.0 < lvl < 1.0:
            raise CofineError(f"coverage level {lvl} must be in (0, 1) (it is 1−α); fix eval.* in the config")
    if not 0 < e.curve_step < e.curve_max - e.curve_min:
        raise CofineError("eval.curve_step must be > 0 and smaller than curve_max − curve_min")
    if e.spread not in ("std", "minmax"):
        raise CofineError(f"eval.spread must be 'std' or 'minmax', got {e.spread!r}")
    if any(lam < 0 for lam in m.cofine_lambdas) or m.main_lambda < 0:
        raise CofineError("methods.cofine_lambdas and methods.main_lambda must be >= 0")
    if m.main_lambda not in m.cofine_lambdas:
        raise CofineError(
            f"methods.main_lambda={m.main_lambda} must be one of methods.cofine_lambdas={m.cofine_lambdas}"
        )
    if not m.seeds or len(set(m.seeds)) != len(m.seeds):
        raise CofineError("methods.seeds must be a non-empty list of distinct integers")
    if not m.ua:
        raise CofineError("methods.ua must be true: every table reports relative change against UA")
    from cofine.training.config import TRAIN_DTYPES

    if PAPER_LABELS not in m.labels or len(set(m.labels)) != len(m.labels) or not set(m.labels) <= set(LABEL_KINDS):
        raise CofineError(f"methods.labels must list distinct kinds of {', '.join(LABEL_KINDS)} including "
                          f"{PAPER_LABELS} (the paper's, which every table compares with), got {m.labels}")
    if "optimal_set" in m.labels and d.distribution != "babyai":
        raise CofineError("methods.labels optimal_set needs babyai data (O(t) comes from the optimal expert); "
                          "remove it or set data.distribution: babyai")

    if cfg.dtype not in (None, *TRAIN_DTYPES):  # every sub-run trains or scores in it
        raise CofineError(f"dtype {cfg.dtype!r} is not one of {', '.join(TRAIN_DTYPES)}; fix dtype in the config")
    from cofine.prompts import prompt_styles

    if cfg.style not in prompt_styles():
        raise CofineError(f"style {cfg.style!r} is not a prompt style; choose one of {', '.join(prompt_styles())}")
    if d.distribution not in DATA_DISTRIBUTIONS:
        raise CofineError(f"data.distribution {d.distribution!r} is not one of {', '.join(DATA_DISTRIBUTIONS)}")
    from cofine.envs.dataset import check_expert

    try:
        check_expert(d.expert)
    except CofineError as err:
        raise CofineError(f"data.expert: {err}") from None
    if d.expert != DEFAULT_EXPERT and d.distribution == "textworld":
        raise CofineError("data.expert applies to babyai only (a TextWorld game's walkthrough is its expert); "
                          "remove data.expert or set data.distribution: babyai")
    if d.families is not None:
        if d.distribution == "textworld":
            from cofine.textworld.games import check_challenges as check_families
        else:
            from cofine.envs.dataset import check_families

        try:
            check_families(d.families)
        except CofineError as err:
            raise CofineError(f"data.families: {err}") from None
    for key in ("n_train", "n_cal", "n_val", "n_ood"):
        if getattr(d, key) < 0 or (key != "n_ood" and getattr(d, key) == 0):
            raise CofineError(f"data.{key} must be positive, got {getattr(d, key)}")
    if d.n_cal_train is not None and not 0 < d.n_cal_train <= d.n_cal:
        raise CofineError(
            f"data.n_cal_train must be in 1..data.n_cal ({d.n_cal}) or null, got {d.n_cal_train}"
        )
    if cfg.runtime.threads is not None and cfg.runtime.threads < 1:
        raise CofineError("runtime.threads must be >= 1 or null")
    if cfg.runtime.workers < 1 or cfg.runtime.score_batch_size < 1 or cfg.runtime.parallel < 1:
        raise CofineError("runtime.workers, runtime.parallel and runtime.score_batch_size must be >= 1")
    if cfg.runtime.backend not in RUNTIME_BACKENDS:
        raise CofineError(f"runtime.backend {cfg.runtime.backend!r} is not one of {', '.join(RUNTIME_BACKENDS)}")
    address = cfg.runtime.ray_address
    if address is not None and address != "auto" and not (address.startswith("ray://") and ":" in address[6:]):
        raise CofineError(f"runtime.ray_address {address!r} must be null (a Ray on this machine), auto (the "
                          "cluster this node is part of) or ray://HOST:PORT (Ray Client)")
    if cfg.runtime.max_retries < 0:
        raise CofineError(f"runtime.max_retries must be >= 0, got {cfg.runtime.max_retries}")
    return cfg


def load_experiment_config(name_or_path: str, overrides: list[str] | None = None) -> ExperimentConfig:
    """Preset name or YAML path + dotted overrides -> validated ExperimentConfig."""
    return _validate(load_config(ExperimentConfig, resolve_config_path(name_or_path), overrides))


ANALYSIS_ONLY_EVAL_KEYS = ("table2_coverages", "curve_min", "curve_max", "curve_step", "spread")
"""eval.* keys read only when the tables are built from the scores on disk (not by any sub-run)."""
FREE_SECTIONS = ("runtime", "methods")
"""Sections that may change between invocations on one run folder: ``runtime`` says how, ``methods`` which
models (more seeds or λ add sub-runs; each model's sub-runs are checked against their own done-markers)."""


def defining_dict(cfg: ExperimentConfig) -> dict:
    """What a run folder's shared sub-runs depend on: the resolved config without :data:`FREE_SECTIONS` and
    without the analysis-only eval keys (changing those on a finished run just rebuilds the tables and plots)."""
    return strip_non_defining(to_dict(cfg))


def strip_non_defining(config: dict) -> dict:
    """``config`` (a resolved config as a dict, e.g. one saved by an older version) less the keys that
    may change between invocations on one run folder."""
    # a key added after the run was saved held its default in that run (data.distribution, share_prefix, ...)
    config = merge_dicts(to_dict(ExperimentConfig()), config)
    d = {k: (dict(v) if isinstance(v, dict) else v) for k, v in config.items() if k not in FREE_SECTIONS}
    for k in ANALYSIS_ONLY_EVAL_KEYS:
        d.get("eval", {}).pop(k, None)
    return d
