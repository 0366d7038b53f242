"""The sweep of paper §4: the plan of sub-runs with their dependencies, and one scheduler that runs it.

Sub-runs (each resumable, each with its own done-marker ``done/<kind>-<name>.json``):
  data/<split>        train, cal, val from D (babyai) and ood = val from D′ (minicity) (§4.1, §4.4);
                      cal_train = the first n_cal_train of cal, for δ inside fine-tuning (optional);
                      prefix-train = the frozen layers' activations of every training prompt (lora.top_layers)
  train/<model>       UA, UI and CoFine(λ) fine-tuned with each seed (Algorithm 2); warm-s<seed> = the
                      shared cross-entropy warm start every model of that seed forks from (warm_start)
  score/<model>       g(·|ℓ) of a model on cal, val and ood (the pre-trained model too)

A sub-run with a marker is reused, never re-run or overwritten; one without is (re)started, and the stage
resumes what it left on disk (e.g. the training checkpoint). The same scheduler runs one sub-run at a time
in this process or P at a time in worker processes (``cofine.workers``); the ETA comes from the measured
sub-run times only.
"""

from __future__ import annotations

import json
import math
import sys
import time
from collections.abc import Callable
from concurrent.futures import FIRST_COMPLETED, Future, wait
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Protocol

from cofine.actions import DEFAULT_EXPERT, PAPER_LABELS
from cofine.errors import CofineError
from cofine.experiments.config import ExperimentConfig, RuntimeSection, train_value
from cofine.io import atomic_write_json, disk_full_means, read_json_object

DATA_SPLITS = ("train", "cal", "val", "ood")
SCORED_SPLITS = ("cal", "val", "ood")


EXPERT = PAPER_LABELS  # the paper's truth: the dataset's action at every step (TrainConfig.labels)
# methods.labels kinds other than the paper's: the tag they add to a model's name and a group's key, and
# the words they add to its label
LABEL_TAGS = {"optimal_set": "oset"}
LABEL_WORDS = {"optimal_set": "O(t) labels"}


@dataclass(frozen=True)
class Group:
    """Models that differ only in their seed: one row of a table (``lam`` only for CoFine); ``labels`` is
    the truth they were trained on (``methods.labels``)."""

    method: str  # pretrained | ua | ui | cofine | warm
    lam: float | None = None
    labels: str = EXPERT

    @property
    def key(self) -> str:
        """``pretrained``, ``ua``, ``ui``, ``cofine-l0.1`` (``ua+oset`` for O(t) labels): the group's name in
        results.json."""
        key = f"cofine-l{self.lam:g}" if self.method == "cofine" else self.method
        return key if self.labels == EXPERT else f"{key}+{LABEL_TAGS[self.labels]}"

    @property
    def label(self) -> str:
        if self.method == "cofine":
            name = f"CoFine λ={self.lam:g}"
        else:
            name = {"pretrained": "Pre-trained", "ua": "UA", "ui": "UI", "warm": "warm start"}[self.method]
        return name if self.labels == EXPERT else f"{name}, {LABEL_WORDS[self.labels]}"

    @property
    def rank(self) -> tuple[int, int, float]:
        """Plot and table order: pre-trained, UA, UI, then CoFine by λ; other label kinds after the paper's."""
        kind = 0 if self.labels == EXPERT else 1 + list(LABEL_TAGS).index(self.labels)
        return kind, {"pretrained": 0, "ua": 1, "ui": 2}.get(self.method, 3), self.lam or 0.0

    @classmethod
    def parse(cls, key: str) -> Group:
        """The inverse of :attr:`key` (results.json written earlier names groups by key)."""
        key, _, tag = key.partition("+")
        labels = next((k for k, t in LABEL_TAGS.items() if t == tag), EXPERT) if tag else EXPERT
        if key.startswith("cofine-l"):
            return cls("cofine", float(key.removeprefix("cofine-l")), labels)
        return cls(key, None, labels)


@dataclass(frozen=True)
class Model:
    """One model of the sweep: ``method`` trained with ``lam`` (the loss's λ), ``seed`` and ``labels``."""

    method: str
    lam: float | None
    seed: int | None
    labels: str = EXPERT

    @property
    def name(self) -> str:
        """``pretrained``, ``ua-l0-s0``, ``ui-l1-s0`` (``ui-s0`` when λ is the default), ``cofine-l0.1-s0``,
        ``warm-s0``; ``ua-l0-s0-oset`` for O(t) labels."""
        if self.method == "pretrained":
            return "pretrained"
        if self.method == "warm":
            return f"warm-s{self.seed}"
        lam = "0" if self.method == "ua" else None if self.lam is None else f"{self.lam:g}"
        name = f"{self.method}{'' if lam is None else '-l' + lam}-s{self.seed}"
        return name if self.labels == EXPERT else f"{name}-{LABEL_TAGS[self.labels]}"

    @property
    def group(self) -> Group:
        return Group(self.method, self.lam if self.method == "cofine" else None, self.labels)


PRETRAINED = Model("pretrained", None, None)


@dataclass
class SubRun:
    """One resumable unit of the sweep; ``spec`` is everything its output depends on."""

    kind: str  # data | train | score
    name: str
    spec: dict[str, Any]
    deps: tuple[str, ...] = ()
    model: Model | None = None  # train and score sub-runs

    @property
    def key(self) -> str:
        return f"{self.kind}/{self.name}"


class Stages(Protocol):
    """What the sweep needs from the layers below (``stages.RealStages``; the tests' fake)."""

    def __call__(self, subrun: SubRun, out: Path) -> dict:
        """Execute one sub-run into ``out``; returns a JSON-able summary for its done-marker."""

    def check(self, subruns: list[SubRun], out: Path) -> None:
        """Validate every sub-run's config before the run folder is claimed (a bad key fails early)."""

    def worker_init(self) -> None:
        """Runs first in every worker process (e.g. torch threads)."""

    def mean_steps(self, subrun: SubRun) -> float:
        """Mean expert steps (one prompt each) per scenario of a data sub-run, for ``--plan``."""

    def train_examples(self, spec: dict, out: Path, steps: float) -> tuple[int, int]:
        """(training examples, δ recalibrations) of a training spec whose training split has ``steps``
        steps per scenario, for ``--plan``'s a-priori figure."""

    def machine(self) -> str:
        """This machine in words, for the report."""


def trained_models(cfg: ExperimentConfig) -> list[Model]:
    """Every fine-tuned model of the sweep (§4.1 baselines and Table 3's λ), in plan order; each label kind
    of ``methods.labels`` after the paper's trains UA and CoFine at the main λ again (UI has no set form)."""
    m = cfg.methods
    out = [Model("ua", 0.0, s) for s in m.seeds]
    if m.ui:
        out += [Model("ui", m.ui_lambda, s) for s in m.seeds]
    for lam in m.cofine_lambdas:
        seeds = m.seeds if lam == m.main_lambda or m.ablation_seeds is None else m.ablation_seeds
        out += [Model("cofine", lam, s) for s in seeds]
    for kind in (k for k in m.labels if k != EXPERT):
        out += [Model("ua", 0.0, s, kind) for s in m.seeds] + [Model("cofine", m.main_lambda, s, kind) for s in m.seeds]
    return out


def scored_splits(cfg: ExperimentConfig) -> list[str]:
    return [s for s in SCORED_SPLITS if s != "ood" or cfg.data.n_ood > 0]


def _data_spec(cfg: ExperimentConfig, split: str) -> dict[str, Any]:
    d = cfg.data
    n = {"train": d.n_train, "cal": d.n_cal, "val": d.n_val, "ood": d.n_ood}[split]
    if d.distribution == "textworld":  # its own ood split: the same challenges with larger games
        return {"distribution": "textworld", "split": split, "n": n, "seed": d.seed, "families": d.families,
                "horizon_cap": d.horizon_cap}
    spec = {"distribution": "minicity" if split == "ood" else "babyai", "split": "val" if split == "ood" else split,
            "n": n, "seed": d.seed, "families": d.families, "horizon_cap": d.horizon_cap}
    if d.expert != DEFAULT_EXPERT:  # only then: the bot's specs (and so its done-markers) stay as they were
        spec["expert"] = d.expert
    return spec


def plan_subruns(cfg: ExperimentConfig, model: str | None) -> list[SubRun]:
    """All sub-runs in dependency order; ``model`` is the resolved base model to load."""
    splits = scored_splits(cfg)
    base = {"model": model, "dtype": cfg.dtype, "style": cfg.style}
    if cfg.share_prefix:  # only then, as data.expert above
        base["share_prefix"] = True
    subs = [SubRun("data", s, _data_spec(cfg, s)) for s in DATA_SPLITS if _data_spec(cfg, s)["n"] > 0]
    cal = "cal"
    if cfg.data.n_cal_train is not None and cfg.data.n_cal_train < cfg.data.n_cal:
        cal = "cal_train"
        subs.append(SubRun("data", cal, {"subset_of": "cal", "n": cfg.data.n_cal_train}, ("data/cal",)))
    data_keys = tuple(f"data/{s}" for s in splits)
    if cfg.methods.pretrained:
        spec = {**base, "adapter": None, "splits": splits}
        subs.append(SubRun("score", "pretrained", spec, data_keys, PRETRAINED))
    train_deps: tuple[str, ...] = ("data/train", f"data/{cal}")
    top_layers = train_value(cfg, "lora.top_layers")
    if top_layers is not None:  # h_N of every training prompt once, before any training run needs it
        subs.append(SubRun("data", "prefix-train", {**base, "prefix_of": "train", "top_layers": top_layers},
                           ("data/train",)))
        train_deps = (*train_deps, "data/prefix-train")
    common = {**base, "alpha": round(1.0 - cfg.eval.coverage, 10), "cal": cal, "train": cfg.train}
    warm = cfg.warm_start.enabled
    if warm:  # one cross-entropy warm start per seed; every model of that seed forks from it
        for seed in sorted({trained.seed for trained in trained_models(cfg)}):
            w = Model("warm", 0.0, seed)
            spec = {**common, "method": "ua", "lambda": 0.0, "seed": seed, "train_extra": cfg.warm_start.train}
            subs.append(SubRun("train", w.name, spec, train_deps, w))
    for trained in trained_models(cfg):
        spec = {**common, "method": trained.method, "lambda": trained.lam, "seed": trained.seed}
        if trained.labels != EXPERT:  # only then, so the paper's models keep their specs and done-markers
            spec["labels"] = trained.labels
        deps = train_deps
        if warm:
            w = Model("warm", 0.0, trained.seed)
            spec["init"] = f"runs/{w.name}/adapter"
            deps = (*train_deps, f"train/{w.name}")
        subs.append(SubRun("train", trained.name, spec, deps, trained))
        sspec = {**base, "adapter": f"runs/{trained.name}/adapter", "splits": splits}
        subs.append(SubRun("score", trained.name, sspec, (f"train/{trained.name}", *data_keys), trained))
    return subs


# ----------------------------------------------------------------- the a-priori figure of --plan

COSTS_FILE = Path(__file__).with_name("costs.yaml")
COST_UNITS = ("prompt", "prompt_top", "example", "example_top", "scenario")


@dataclass(frozen=True)
class CostTable:
    """``costs.yaml``, read once: seconds per unit of every row and each row's provenance (CPU, date, the
    run it was measured on); TextWorld's factors ``prompt_scale`` (its prompts against the rows' focus
    prompts), ``game`` and ``cached_game`` (seconds to make a game, to read one from the game cache); and
    ``share_prefix``'s factors on the ``prompt`` and ``prompt_top`` costs. Only ``--plan`` and the run's
    opening estimate use it."""

    rows: dict[str, dict[str, float]]
    provenance: dict[str, dict[str, str]]
    textworld: dict[str, float]
    share_prefix: dict[str, float]


def load_costs(path: Path = COSTS_FILE) -> CostTable:
    """The a-priori cost table in ``path``; a CofineError naming the file and the row when it is malformed."""
    from cofine.config import read_yaml_mapping

    table = read_yaml_mapping(path, "src/cofine/experiments/costs.yaml")
    rows = table.get("rows")
    if not isinstance(rows, dict) or not rows:
        raise CofineError(f"{path}: no 'rows' mapping of a-priori costs; restore the file from the package")
    costs, provenance = {}, {}
    for name, row in rows.items():
        units = {k: row.get(k) for k in COST_UNITS} if isinstance(row, dict) else {}
        if not units or any(isinstance(v, bool) or not isinstance(v, int | float) or v < 0 for v in units.values()):
            raise CofineError(f"{path}: row {name!r} needs a number >= 0 for each of {', '.join(COST_UNITS)}")
        costs[name] = {k: float(v) for k, v in units.items()}
        provenance[name] = {k: str(v) for k, v in (row.get("provenance") or {}).items()}
    tw = table.get("textworld") or {}
    sp = table.get("share_prefix") or {}
    return CostTable(
        rows=costs,
        provenance=provenance,
        textworld={k: float(tw.get(k, d)) for k, d in (("prompt_scale", 2.0), ("game", 12.0), ("cached_game", 0.4))},
        share_prefix={unit: float(sp.get(f"{unit}_scale", 1.0)) for unit in ("prompt", "prompt_top")},
    )


COSTS = load_costs()
A_PRIORI_COSTS, A_PRIORI_PROVENANCE = COSTS.rows, COSTS.provenance


def a_priori_seconds(subrun: SubRun, cfg: ExperimentConfig, costs: dict[str, float], steps: dict[str, float],
                     train_examples: Callable[[dict], tuple[int, int]], measured: bool = False) -> float:
    """A rough cost of one sub-run from :data:`A_PRIORI_COSTS` and ``steps`` (prompts per scenario of each
    data split, measured by ``Stages.mean_steps``); ``--plan`` only, the sweep's ETA is measured.
    ``measured``: ``costs`` were timed on this machine with the run's own path (``--plan --measure``), so
    the share_prefix factors are in them already."""
    top = train_value(cfg, "lora.top_layers") is not None
    if cfg.data.distribution == "textworld":  # longer prompts; games take seconds to make unless cached
        tw = COSTS.textworld
        costs = {k: v * (tw["prompt_scale"] if k.startswith(("prompt", "example")) else 1.0)
                 for k, v in costs.items()}
        if subrun.kind == "data" and "distribution" in subrun.spec:
            from cofine.textworld.generate import cached_games

            s = subrun.spec
            cached = cached_games(s["split"], s["n"], s["seed"], s["families"])
            return cached * tw["cached_game"] + (s["n"] - cached) * tw["game"]
    if cfg.share_prefix and not measured:  # fewer tokens run: the measured factors, not the token counts
        costs = {**costs, **{unit: costs[unit] * f for unit, f in COSTS.share_prefix.items()}}
    prompt = costs["prompt_top" if top else "prompt"]
    if subrun.kind == "data":
        if "prefix_of" in subrun.spec:
            return steps["train"] * cfg.data.n_train * costs["prompt"]
        return subrun.spec["n"] * costs["scenario"]
    if subrun.kind == "score":
        n = sum(_data_spec(cfg, s)["n"] * steps[s] for s in subrun.spec["splits"])
        return n * (costs["prompt"] if subrun.model == PRETRAINED else prompt)
    examples, recal = train_examples(subrun.spec)
    n_cal = cfg.data.n_cal_train or cfg.data.n_cal
    return examples * costs["example_top" if top else "example"] + (recal + 1) * steps["cal"] * n_cal * prompt


def a_priori_row(cfg: ExperimentConfig) -> str:
    """The row of :data:`A_PRIORI_COSTS` for this config's model and machine: the device, and on a CPU
    the dtype that ``auto`` resolves to (native bf16 or fp32: 2-6x apart in our measurements) and, in
    fp32, whether the CPU has AVX-512 (without it, ~2x slower again)."""
    from cofine.scoring import is_tiny_model

    if is_tiny_model(cfg.model):
        return "tiny"
    import torch

    from cofine.scoring.device import cpu_has_avx512, resolve_device, resolve_dtype

    device = resolve_device(cfg.runtime.device)
    if device.type == "cuda":
        return "cuda"
    if resolve_dtype(cfg.dtype, device) == torch.bfloat16:
        return "cpu-bf16"
    return "cpu-fp32" if cpu_has_avx512() else "cpu-fp32-avx2"


def _estimate(subruns: list[SubRun], cfg: ExperimentConfig, stages: Stages, out: Path, row: str,
              measured: dict[str, float] | None = None) -> tuple[list[tuple[SubRun, float | None]], float, int]:
    """Each sub-run with its a-priori seconds from cost row ``row``, or the ``measured`` costs (None where
    ``out`` holds its done-marker), the minutes left for ``runtime.parallel`` (rounded up) and how many
    sub-runs are done."""
    steps = {sub.name: stages.mean_steps(sub) for sub in subruns if sub.kind == "data" and "distribution" in sub.spec}
    done = {sub.key for sub in subruns if out.is_dir() and read_marker(out, sub) is not None}
    each: list[tuple[SubRun, float | None]] = []
    for subrun in subruns:
        if subrun.key in done:
            each.append((subrun, None))
            continue
        each.append((subrun, a_priori_seconds(subrun, cfg, measured or A_PRIORI_COSTS[row], steps,
                                              lambda spec: stages.train_examples(spec, out, steps["train"]),
                                              measured=measured is not None)))
    total = sum(s for _, s in each if s is not None)
    return each, math.ceil(total / cfg.runtime.parallel / 60), len(done)


def plan_lines(subruns: list[SubRun], cfg: ExperimentConfig, stages: Stages, out: Path,
               nodes: list | None = None, measured: tuple[dict[str, float], str] | None = None) -> list[str]:
    """``--plan``: every sub-run with its a-priori minutes (or ``done, reused`` where ``out`` holds its
    done-marker) and a rough total of what is left for ``runtime.parallel``; the prompts per scenario come
    from the first scenarios of each split (``Stages.mean_steps``). With ``runtime.backend: ray``,
    ``nodes`` (``executors.NodeInfo`` of the cluster) give :func:`cluster_lines` instead of that total.
    ``measured``: (costs, what was measured) of ``--plan --measure``, used instead of the a-priori row."""
    row = a_priori_row(cfg)
    each, minutes, n_done = _estimate(subruns, cfg, stages, out, row, measured[0] if measured else None)
    lines = [f"{i:>3}. {subrun.key:<28}  done, reused" if s is None else f"{i:>3}. {subrun.key:<28} ~{s / 60:6.1f} min"
             for i, (subrun, s) in enumerate(each, 1)]
    reused = f" ({n_done} of {len(subruns)} sub-runs done in {out}, reused)" if n_done else ""
    if cfg.runtime.backend == "ray" and nodes is not None:
        return lines + cluster_lines(subruns, cfg, stages, out, nodes, reused)
    p = cfg.runtime.parallel
    at_once = f", {p} sub-runs at a time" if p > 1 else ""
    if measured is not None:
        lines.append(f"total ~{minutes} min{reused} ({measured[1]}{at_once}; the sweep's own ETA is measured)")
        return lines
    if cfg.share_prefix:
        at_once += ", prompts scaled by costs.yaml's share_prefix factors"
    lines.append(f"total ~{minutes} min{reused} (a-priori estimate from A_PRIORI_COSTS['{row}']"
                 f"{at_once}; the sweep's own ETA is measured)")
    return lines


GPU_SCENARIOS = (1, 4, 8)  # --plan with the Ray backend: what these many GPUs would take


def schedule_seconds(each: list[tuple[SubRun, float | None]], model_slots: int, data_slots: int) -> float:
    """The wall clock of the sub-runs' a-priori seconds under the scheduler's rule: each one as soon as its
    dependencies are done and a slot is free, in plan order; sub-runs that load a model (:func:`loads_model`)
    take one of ``model_slots`` (GPUs, or CPU slots on a cluster without them), data generation one of
    ``data_slots``. Sub-runs already done (seconds None) count as finished at the start."""
    done = {subrun.key for subrun, s in each if s is None}
    waiting = [(subrun, s) for subrun, s in each if s is not None]
    running: list[tuple[float, str, bool]] = []  # (end, key, takes a model slot)
    now = 0.0
    while waiting or running:
        free = {True: model_slots - sum(m for *_, m in running), False: data_slots - sum(not m for *_, m in running)}
        for subrun, s in list(waiting):
            m = loads_model(subrun)
            if free[m] > 0 and all(d in done for d in subrun.deps):
                waiting.remove((subrun, s))
                running.append((now + s, subrun.key, m))
                free[m] -= 1
        if not running:  # what is left waits on something not in the plan: the run itself refuses that
            break
        running.sort()
        now, key, _ = running.pop(0)
        done.add(key)
    return now


def cluster_lines(subruns: list[SubRun], cfg: ExperimentConfig, stages: Stages, out: Path, nodes: list,
                  reused: str = "") -> list[str]:
    """``--plan`` with ``runtime.backend: ray``: the cluster's nodes, CPUs and GPUs, what each sub-run asks
    for, the estimate for that cluster (a schedule of the a-priori times, :func:`schedule_seconds`), and
    for a real model what 1, 4 and 8 GPUs would take (the ``cuda`` row)."""
    from cofine.experiments.executors import task_cpus, wants_gpus
    from cofine.scoring import is_tiny_model

    address = cfg.runtime.ray_address or "null: a Ray started on this machine"
    cpus, gpus = sum(n.cpus for n in nodes), sum(n.gpus for n in nodes)
    lines = [f"Ray cluster (runtime.ray_address={address}): {len(nodes)} node(s), {cpus:g} CPUs, {gpus:g} GPUs"]
    for n in nodes:
        extra = "".join(f", {k} {v:g}" for k, v in n.resources)
        lines.append(f"  node {n.host}{f' ({n.ip})' if n.ip else ''}: {n.cpus:g} CPUs, {n.gpus:g} GPUs{extra}")
    c = task_cpus(cfg.runtime.threads)
    use_gpus = wants_gpus(cfg.runtime.device, nodes, cfg.runtime.ray_address)
    data_slots = sum(int(n.cpus // c) for n in nodes)
    model_slots = sum(min(int(n.gpus), int(n.cpus // c)) for n in nodes) if use_gpus else data_slots
    if data_slots == 0 or model_slots == 0:
        raise CofineError(f"no node of the Ray cluster has runtime.threads={c} CPUs{' and a GPU' if use_gpus else ''} "
                          "free for a sub-run; lower runtime.threads or add nodes")
    tiny = is_tiny_model(cfg.model)
    row = "cuda" if use_gpus and not tiny else a_priori_row(cfg)
    each, _, _ = _estimate(subruns, cfg, stages, out, row)
    wall = math.ceil(schedule_seconds(each, model_slots, data_slots) / 60)
    asks = f"{c} CPU(s)" + (" + 1 GPU where it loads the model (training, scoring, the frozen-prefix pass)"
                            if use_gpus else "")
    lines.append(f"each sub-run asks for {asks}: {model_slots} model sub-run(s) and {data_slots} in all at a time")
    lines.append(f"total ~{wall} min on this cluster{reused} (a-priori estimate from A_PRIORI_COSTS['{row}'], the "
                 "sub-runs scheduled over those slots after their dependencies; the sweep's own ETA is measured)")
    if not tiny:
        each, _, _ = _estimate(subruns, cfg, stages, out, "cuda")
        spans = [f"{g} GPU{'s' if g > 1 else ''} ~{math.ceil(schedule_seconds(each, g, max(g, data_slots)) / 60)} min"
                 for g in GPU_SCENARIOS]
        lines.append(f"on GPUs (one sub-run each, A_PRIORI_COSTS['cuda'], {A_PRIORI_PROVENANCE['cuda'].get('measured', '')}"
                     f"): {', '.join(spans)}")
    return lines


def opening_lines(subruns: list[SubRun], cfg: ExperimentConfig, stages: Stages, out: Path) -> list[str]:
    """What a run says before it starts: ``--plan``'s estimate for this machine, labelled as an estimate;
    on a CPU that computes in fp32, why (no native bf16, or dtype fp32 asked for) and what the same plan
    would take with native bf16; and what is quicker (``smoke``)."""
    from cofine.scoring import is_tiny_model

    row = a_priori_row(cfg)
    _, minutes, n_done = _estimate(subruns, cfg, stages, out, row)
    left = f" for the {len(subruns) - n_done} of {len(subruns)} sub-runs not done yet" if n_done else ""
    at_once = f", {cfg.runtime.parallel} sub-runs at a time" if cfg.runtime.parallel > 1 else ""
    lines = [f"cofine experiment {cfg.name}: estimate ~{minutes} min on this machine{left} (a-priori, from "
             f"--plan's figures for {row}{at_once}; an estimate, not a measurement: the ETA below is measured)"]
    if A_PRIORI_PROVENANCE[row].get("checked"):
        lines.append(f"  that row against measured runs: {A_PRIORI_PROVENANCE[row]['checked']}")
    if row.startswith("cpu-fp32"):
        _, bf16, _ = _estimate(subruns, cfg, stages, out, "cpu-bf16")
        if cfg.dtype == "fp32":
            why = "dtype fp32 was asked for, so cofine computes in fp32"
        else:
            why = "this CPU has no native bf16 (no amx_bf16 or avx512_bf16 in /proc/cpuinfo), so cofine computes in fp32"
        if row == "cpu-fp32-avx2":
            why += ", and without AVX-512 its fp32 kernels are slower again"
        lines.append(f"  slower here: {why}; with native bf16 (e.g. AMX) the same plan is ~{bf16} min")
    if not is_tiny_model(cfg.model):
        lines.append("  quicker: `cofine experiment smoke` runs the whole pipeline on a tiny random-weight model in "
                     "about 2 min (its numbers say nothing about the method); `--plan` lists every sub-run's estimate")
    return lines


# ----------------------------------------------------------------- done-markers

def marker_path(out: Path, subrun: SubRun) -> Path:
    return out / "done" / f"{subrun.kind}-{subrun.name}.json"


def _jsonable(x: Any) -> Any:
    return json.loads(json.dumps(x, sort_keys=True))


def read_marker(out: Path, subrun: SubRun) -> dict | None:
    """The done-marker of ``subrun`` or None; a marker written for another spec is an error (never re-run)."""
    p = marker_path(out, subrun)
    if not p.is_file():
        return None
    m = read_json_object(p, f"done-marker of sub-run {subrun.key}",
                         fix=f"delete it to re-run sub-run {subrun.key} (its outputs are kept)")
    if _jsonable(m.get("spec")) != _jsonable(subrun.spec):
        raise CofineError(
            f"sub-run {subrun.key} in {out} finished with a different spec than planned now; "
            "use a new --out (finished sub-runs are never overwritten)"
        )
    return m


def run_one(execute: Callable[[SubRun, Path], dict], subrun: SubRun, out: Path) -> dict:
    """Execute ``subrun`` and write its done-marker (in this process or in a worker, so a finished sub-run's
    marker is on disk at once), with where it ran (``executors.placement``: host, GPU, Ray node); a full
    disk becomes a DiskFullError naming the sub-run and the fix. A retry of a sub-run whose marker is
    already on disk (its worker was lost after writing it) returns that marker: a retry is idempotent."""
    from cofine.experiments.executors import placement

    done = read_marker(out, subrun)
    if done is not None:
        return done
    t = time.monotonic()
    with disk_full_means(f"disk full while running sub-run {subrun.key} in {out}: free space on that disk and run "
                         f"the same command again (finished sub-runs are kept and reused, {subrun.key} resumes)"):
        summary = execute(subrun, out)
        m = {"key": subrun.key, "spec": subrun.spec, "meta": asdict(subrun.model) if subrun.model else {},
             "elapsed_s": time.monotonic() - t, "summary": summary, "node": placement()}
        atomic_write_json(marker_path(out, subrun), _jsonable(m))
    return m


def loads_model(subrun: SubRun) -> bool:
    """Whether ``subrun`` computes with the LLM (training, scoring, the frozen-prefix pass), so that it
    asks for a GPU where there is one; generating scenarios needs CPUs only."""
    return subrun.kind != "data" or "prefix_of" in subrun.spec


# ----------------------------------------------------------------- progress with a measured ETA

def hms(s: float) -> str:
    s = int(max(0, round(s)))
    return f"{s // 3600}:{s % 3600 // 60:02d}:{s % 60:02d}"


def eta_class(subrun: SubRun) -> str:
    """Sub-runs whose measured times predict each other: warm starts and the frozen-prefix pass apart."""
    if subrun.kind == "train" and subrun.model is not None and subrun.model.method == "warm":
        return "train-warm"
    if subrun.kind == "data" and "prefix_of" in subrun.spec:
        return "data-prefix"
    if subrun.kind == "score" and subrun.model == PRETRAINED:
        return "score-pretrained"
    return subrun.kind


@dataclass
class Progress:
    """``[i/N] kind name: what (elapsed, ETA)`` lines; the ETA is the mean measured time of each class of
    sub-run (``eta_class``) for every unfinished one, less what the running ones have run, divided by the
    sub-runs at a time. Until a class has been timed, the ETA is a lower bound and says so."""

    subruns: list[SubRun]
    parallel: int = 1
    stream: Any = None
    t0: float = field(default_factory=time.monotonic)
    measured: dict[str, list[float]] = field(default_factory=dict)
    running: dict[str, float] = field(default_factory=dict)  # key -> start
    finished: set[str] = field(default_factory=set)

    def record(self, subrun: SubRun, elapsed: float | None) -> None:
        """``subrun`` is done; ``elapsed`` (also of one done in an earlier invocation) times its class."""
        self.finished.add(subrun.key)
        self.running.pop(subrun.key, None)
        if elapsed:
            self.measured.setdefault(eta_class(subrun), []).append(elapsed)

    def eta(self) -> tuple[float, list[str]]:
        """(seconds, the classes not timed yet whose sub-runs are not counted)."""
        now, total, unknown = time.monotonic(), 0.0, []
        for s in self.subruns:
            times = self.measured.get(eta_class(s))
            if s.key in self.finished:
                continue
            if not times:
                unknown.append(eta_class(s))
                continue
            total += max(0.0, sum(times) / len(times) - (now - self.running.get(s.key, now)))
        return total / max(1, self.parallel), sorted(set(unknown))

    def say(self, i: int, subrun: SubRun, what: str) -> None:
        if what == "started":
            self.running[subrun.key] = time.monotonic()
        eta, unknown = self.eta()
        if not unknown:
            est = f"ETA {hms(eta)}"
        else:
            est = f"ETA > {hms(eta)}, " if eta > 0 else "ETA: "
            est += f"no {', '.join(unknown)} sub-run timed yet"
        n = len(self.subruns)
        self.print(f"[{i:>{len(str(n))}}/{n}] {subrun.kind} {subrun.name}: {what} "
                   f"(elapsed {hms(time.monotonic() - self.t0)}, {est})")

    def print(self, msg: str) -> None:
        if self.stream is not False:
            print(msg, file=self.stream or sys.stderr, flush=True)


# ----------------------------------------------------------------- the scheduler

def run_sweep(subruns: list[SubRun], out: Path, stages: Stages, parallel: int = 1,
              progress: Progress | None = None, runtime: RuntimeSection | None = None) -> dict[str, dict]:
    """Run every sub-run not yet done, as many at a time as the executor has slots, each as soon as its
    dependencies are done (plan order otherwise); returns {key: marker + {"ran": bool}} for every sub-run.

    ``runtime`` (default: the local backend with ``parallel``) picks the executor (``executors``): this
    process, spawned workers (``parallel`` > 1, ``stages.worker_init`` first) or Ray tasks; this one
    scheduler runs them all. A sub-run that fails with a CofineError is not retried; one that fails
    otherwise (its Ray worker or node lost, an exception from below) is submitted again, up to
    ``runtime.max_retries`` times, and resumes from what it left on disk. On a final error no new
    sub-run starts, the running ones finish (their markers are kept), then the first error is raised.
    Ctrl-C or SIGTERM stops the workers or cancels the Ray tasks at once; a local worker that dies
    (killed, out of memory) becomes a CofineError naming the sub-runs that were running. Run the same
    command again to resume.
    """
    from cofine.experiments.executors import open_executor

    runtime = runtime or RuntimeSection(parallel=parallel)
    prog = progress or Progress(subruns, runtime.parallel)
    markers: dict[str, dict] = {}
    pending: list[tuple[int, SubRun]] = []
    for i, subrun in enumerate(subruns, 1):
        m = read_marker(out, subrun)
        if m is None:
            pending.append((i, subrun))
            continue
        markers[subrun.key] = {**m, "ran": False}
        prog.record(subrun, m.get("elapsed_s"))
        prog.say(i, subrun, "done earlier, reused")
    planned = {subrun.key for subrun in subruns}
    for _, subrun in pending:
        missing = [d for d in subrun.deps if d not in planned]
        if missing:
            raise CofineError(f"sub-run {subrun.key} needs {', '.join(missing)}, which the plan does not hold")
    if pending:
        # an exception inside stops what is in flight (workers terminated, Ray tasks cancelled)
        with open_executor(runtime, stages.worker_init, out) as executor:
            error = _schedule(executor, pending, out, stages, prog, markers, runtime.max_retries)
        if error is not None:  # raised after the executor closed normally: every sub-run that ran has finished
            raise error
    prog.print(f"all {len(subruns)} sub-runs done (elapsed {hms(time.monotonic() - prog.t0)})")
    return markers


def _schedule(executor, pending: list, out: Path, stages: Stages, prog: Progress, markers: dict,
              max_retries: int) -> BaseException | None:
    """Submit ready sub-runs until none is left; returns the first sub-run error (a cycle is one)."""
    from concurrent.futures.process import BrokenProcessPool

    running: dict[Future, tuple[int, SubRun]] = {}
    retries: dict[str, int] = {}
    error: BaseException | None = None
    try:
        while pending or running:
            ready = next(((i, subrun) for i, subrun in pending if all(d in markers for d in subrun.deps)), None)
            slots = executor.slots
            prog.parallel = slots
            if error is None and ready is not None and len(running) < slots:
                pending.remove(ready)
                prog.say(*ready, "started" if ready[1].key not in retries else f"retry {retries[ready[1].key]}")
                fut = executor.submit(run_one, stages, ready[1], out, model=loads_model(ready[1]))
                running[fut] = ready
            elif running:
                wait(running, return_when=FIRST_COMPLETED)
            else:
                break
            for fut in [f for f in running if f.done()]:
                exc = fut.exception()
                if isinstance(exc, BrokenProcessPool):
                    raise exc  # ``fut`` stays in ``running``: it is named below
                i, subrun = running.pop(fut)
                if exc is None:
                    _finished(fut.result(), i, subrun, prog, markers)
                elif error is None and not isinstance(exc, CofineError) and retries.get(subrun.key, 0) < max_retries:
                    retries[subrun.key] = retries.get(subrun.key, 0) + 1
                    prog.say(i, subrun, f"failed ({_one_line(exc)}); retry {retries[subrun.key]} of {max_retries} "
                                        "resumes from what it left on disk")
                    pending.insert(0, (i, subrun))
                else:
                    prog.say(i, subrun, f"failed: {_one_line(exc)}")
                    error = error or exc
    except BrokenProcessPool:
        lost = []
        for fut, (i, subrun) in running.items():  # record what had finished well before the pool broke
            if fut.done() and not fut.cancelled() and fut.exception() is None:
                _finished(fut.result(), i, subrun, prog, markers)
            else:
                lost.append(subrun.key)
        raise CofineError(
            f"a worker process died while running {', '.join(lost) or 'a sub-run'} (killed or out of memory?); "
            "run the same command again to resume (finished sub-runs are kept), with runtime.parallel=1 if "
            "memory is short"
        ) from None
    if error is None and pending:
        error = CofineError(
            f"sub-runs {', '.join(subrun.key for _, subrun in pending)} wait on each other (a cycle in the plan's deps)"
        )
    return error


def _one_line(exc: BaseException) -> str:
    """An exception in one line: its message's first line, or its type where it has none."""
    text = str(exc).strip()
    return text.splitlines()[0] if text else type(exc).__name__


def _finished(m: dict, i: int, subrun: SubRun, prog: Progress, markers: dict) -> None:
    from cofine.experiments.executors import where

    markers[subrun.key] = {**m, "ran": True}
    prog.record(subrun, m["elapsed_s"])
    prog.say(i, subrun, f"finished in {hms(m['elapsed_s'])} on {where(m.get('node'))}")
