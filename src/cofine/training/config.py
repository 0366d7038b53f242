"""``TrainConfig``: the resolved configuration of one fine-tuning run (Alg. 2, Appendix B defaults).

Loaded with :func:`load_train_config` (defaults ← YAML ← dotted ``key=value`` overrides; unknown
keys are errors). Two conveniences on top of ``cofine.config``: ``method.lambda`` is accepted as an
alias of ``method.lam`` (``lambda`` is a Python keyword), and ``curriculum: null|off|false``
means "no curriculum" (``curriculum.enabled = false``).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from cofine.actions import PAPER_LABELS
from cofine.config import check_seed, load_config
from cofine.envs import FAMILIES
from cofine.errors import CofineError
from cofine.training.curriculum import check_schedule
from cofine.training.losses import LABELS, check_method


@dataclass
class ModelSection:
    name: str | None = None  # None/"embedded" = Gemma 3 270M; "tiny[:SEED]"; HF id; local path
    dtype: str = "auto"  # auto | bf16 | fp32 (compute dtype; adapter master weights stay fp32)
    device: str | None = None  # None = auto
    # compute the frozen prefix and δ's scoring with a batch's shared first tokens run once
    # (cofine.scoring.shared): fewer tokens, equal to the plain path up to fp32 rounding, its own cache keys
    share_prefix: bool = False


@dataclass
class DataSection:
    train: str | None = None  # M_train JSONL (docs/contracts.md)
    cal: str | None = None  # M_cal JSONL, used for δ (Alg. 1)
    style: str = "paper"  # prompt style (cofine.prompts)


@dataclass
class LoraSection:
    r: int = 16
    alpha: int = 128  # peft lora_alpha ("LoRA scaling 128", Appendix B)
    dropout: float = 0.0
    targets: list[str] = field(default_factory=lambda: ["q_proj", "k_proj", "v_proj", "o_proj"])
    # adapt only the top N decoder layers (None = every layer, the paper); the frozen layers below give
    # the same hidden states in every epoch, so they are computed once (cofine.scoring.prefix)
    top_layers: int | None = None


@dataclass
class OptimSection:
    lr: float = 5e-5
    batch_size: int = 4  # global mini-batch |B| (split across data-parallel processes)
    epochs: int = 30
    steps_per_epoch: int | None = None  # mini-batches per epoch; None = one pass over the phase's pool
    seed: int = 0
    max_grad_norm: float | None = None  # None = no clipping (the paper does not clip)
    schedule: str = "constant"  # constant (the paper) | cosine: decay to 0 over the run after the warm-up
    warmup_steps: int = 0  # linear warm-up from 0 over the first N optimiser steps
    # uniform: passes over the pool without replacement (the paper); balanced: draws with replacement, each
    # expert action of the pool equally likely (a rare action such as "pick up" as often as "go forward")
    sampling: str = "uniform"


@dataclass
class MethodSection:
    name: str = "cofine"  # ua | cofine | ui
    lam: float | None = None  # λ; None = 0.1 for cofine/ui, 0 for ua
    psi: str = "hard"  # hard = 1(p_y ≥ δ) (Appendix B) | sigmoid = σ(T (p_y − δ))
    temperature: float = 50.0  # T for psi=sigmoid
    beta: float = 0.1  # ConfTr sharpness β (UI)


@dataclass
class ConformalSection:
    alpha: float = 0.05  # 1 − α = 0.95
    K: int = 10  # recompute δ every K epochs (Alg. 2 line 5)
    batch_size: int = 16  # scorer batch size for M_cal


@dataclass
class CurriculumSection:
    enabled: bool = True
    start_epochs: list[int] = field(default_factory=lambda: [1, 6, 11, 21])
    families: list[str] = field(default_factory=lambda: list(FAMILIES))
    retain: list[int] = field(default_factory=lambda: [100, 100, 500, 1000])


@dataclass
class TrainConfig:
    model: ModelSection = field(default_factory=ModelSection)
    data: DataSection = field(default_factory=DataSection)
    lora: LoraSection = field(default_factory=LoraSection)
    optim: OptimSection = field(default_factory=OptimSection)
    method: MethodSection = field(default_factory=MethodSection)
    conformal: ConformalSection = field(default_factory=ConformalSection)
    curriculum: CurriculumSection = field(default_factory=CurriculumSection)
    progress: bool = True  # tqdm bar (not part of the run's identity)
    threads: int | None = None  # torch CPU threads; None = torch's default (1 is best on a busy shared CPU)
    prefix_cache: str | None = None  # folder for the frozen-prefix activations (lora.top_layers); None = RAM only
    # start from this adapter (a finished run's adapter/ folder, same base model and LoRA layout) instead
    # of a fresh LoRA: the shared cross-entropy warm start the experiment sweep forks UA and CoFine from
    init_adapter: str | None = None
    # what a step's truth is: "expert" (the dataset's action, the paper) or "optimal_set" (every action on a
    # shortest plan, O(t); needs datasets that carry it): −log Σ_{a∈O} p_a, CoFine's p_y = max_{a∈O} p_a
    labels: str = PAPER_LABELS


# keys that may differ between a run and its --resume: display, CPU threads, the device, and the dataset
# paths (the data's identity is its sha256, checked separately in meta.json), so a moved folder resumes
VOLATILE_KEYS = ("progress", "threads", "model.device", "data.train", "data.cal", "prefix_cache", "init_adapter")
SCHEDULES = ("constant", "cosine")
SAMPLINGS = ("uniform", "balanced")
TRAIN_DTYPES = ("auto", "bf16", "fp32")  # fine-tuning weights (fp16 overflows in Gemma)


def _normalise(data: dict) -> dict:
    cur = data.get("curriculum", {})
    if cur is None or cur is False or (isinstance(cur, str) and cur.lower() in ("off", "none", "null", "false")):
        data["curriculum"] = {"enabled": False}
    method = data.get("method")
    if isinstance(method, dict) and "lambda" in method:
        if "lam" in method and method["lam"] != method["lambda"]:
            raise CofineError("config gives both method.lambda and method.lam; keep one")
        method["lam"] = method.pop("lambda")
    return data


def load_train_config(path: str | Path | None = None, overrides: list[str] | None = None) -> TrainConfig:
    """Defaults ← YAML ``path`` ← ``overrides`` (``a.b=value``), validated (see :func:`validate`)."""
    aliased = [_alias_override(o) for o in overrides or []]
    return validate(load_config(TrainConfig, path, aliased, where="configs/train/", normalise=_normalise))


def _alias_override(ov: str) -> str:
    return "method.lam=" + ov.split("=", 1)[1] if ov.startswith("method.lambda=") else ov


def validate(cfg: TrainConfig) -> TrainConfig:
    """Check values the type system cannot (ranges, names) and resolve λ; returns ``cfg``."""
    check_seed(cfg.optim.seed, "optim.seed (--seed)")
    m = cfg.method
    m.lam = check_method(m.name, m.lam, m.psi)  # None -> the method's default λ
    if cfg.conformal.K <= 0:
        raise CofineError(f"conformal.K (recalibrate δ every K epochs) must be >= 1, got {cfg.conformal.K}")
    if not 0.0 < cfg.conformal.alpha < 1.0:
        raise CofineError(f"conformal.alpha must be in (0, 1), got {cfg.conformal.alpha}; e.g. 0.05 for 95% coverage")
    o = cfg.optim
    for key, val in (("optim.lr", o.lr), ("optim.batch_size", o.batch_size), ("optim.epochs", o.epochs)):
        if not val > 0:
            raise CofineError(f"{key} must be > 0, got {val}")
    if o.steps_per_epoch is not None and o.steps_per_epoch <= 0:
        raise CofineError(f"optim.steps_per_epoch must be >= 1 or null (one pass), got {o.steps_per_epoch}")
    if o.schedule not in SCHEDULES:
        raise CofineError(f"optim.schedule must be one of {', '.join(SCHEDULES)}, got {o.schedule!r}")
    if o.sampling not in SAMPLINGS:
        raise CofineError(f"optim.sampling must be one of {', '.join(SAMPLINGS)}, got {o.sampling!r}")
    if o.warmup_steps < 0:
        raise CofineError(f"optim.warmup_steps must be >= 0, got {o.warmup_steps}")
    if cfg.lora.top_layers is not None and cfg.lora.top_layers < 1:
        raise CofineError(f"lora.top_layers must be >= 1 or null (every layer), got {cfg.lora.top_layers}")
    if cfg.lora.r <= 0 or not cfg.lora.targets:
        raise CofineError("lora.r must be >= 1 and lora.targets must name at least one module")
    if cfg.threads is not None and cfg.threads < 1:
        raise CofineError(f"threads must be >= 1 or null (torch default), got {cfg.threads}")
    if cfg.model.dtype not in TRAIN_DTYPES:
        raise CofineError(f"model.dtype must be {', '.join(TRAIN_DTYPES)}, got {cfg.model.dtype!r}")
    check_schedule(cfg.curriculum)
    if cfg.labels not in LABELS:
        raise CofineError(f"labels must be one of {', '.join(LABELS)}, got {cfg.labels!r}")
    if cfg.labels == "optimal_set" and m.name == "ui":
        raise CofineError("labels=optimal_set trains ua and cofine; ui (ConfTr) has no set-valued form here")
    return cfg
