"""The real stage functions behind each sub-run: they call the lower layers and never re-implement them.

- data:  ``cofine.envs.generate_dataset`` (babyai) or ``cofine.textworld.generate_textworld`` (an episodes
         file) -> ``data/<split>.jsonl`` (+ stats in the done-marker)
- train: ``cofine.training.train`` (Algorithm 2) -> ``runs/<model>/`` (resumes its own checkpoint)
- score: ``cofine.scoring.load_model`` once per model + ``Scorer.score_episodes`` per split ->
         ``scores/<model>/<split>.jsonl`` (``cofine.scores_file`` format)

After the data stage every split is read as episodes (:func:`split_episodes`: an episodes file as it is,
a BabyAI dataset through ``cofine.prompts.episodes_from_records`` in the experiment's style), so scoring,
the frozen-prefix pass and training share one code path for both domains.
"""

from __future__ import annotations

import hashlib
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from cofine.actions import DEFAULT_EXPERT
from cofine.config import as_overrides, flatten_dict
from cofine.errors import CofineError
from cofine.experiments.config import ExperimentConfig, train_value
from cofine.experiments.sweep import SubRun
from cofine.io import read_json_object, read_jsonl, write_jsonl
from cofine.scoring.device import machine_description, set_threads, threads_per_process

# train.* keys the experiment sets itself for every sub-run (use the experiment's own keys instead)
RESERVED_TRAIN_KEYS = {
    "model.name": "model",
    "model.dtype": "dtype",
    "model.device": "runtime.device",
    "model.share_prefix": "share_prefix",
    "data.train": "data.n_train",
    "data.cal": "data.n_cal",
    "data.style": "style",
    "optim.seed": "methods.seeds",
    "method.name": "methods.*",
    "method.lam": "methods.cofine_lambdas / methods.ui_lambda",
    "method.lambda": "methods.cofine_lambdas / methods.ui_lambda",
    "conformal.alpha": "eval.coverage",
    "progress": "runtime.progress",
    "threads": "runtime.threads",
    "prefix_cache": "(the experiment's own prefix-cache/ folder)",
    "init_adapter": "warm_start.enabled",
    "labels": "methods.labels",
}
PLAN_SAMPLE = 32  # scenarios per split whose steps --plan counts (the same first ones the sweep generates)
PLAN_SAMPLE_TEXTWORLD = 6  # TextWorld games are seconds each to make (then cached): fewer for --plan
PLAN_MEASURE = 3  # cal scenarios whose prompts --plan --measure times (about 25 prompts)
PREFIX_DIR = "prefix-cache"  # frozen-prefix activations shared by every sub-run (lora.top_layers)
BARRIER_TIMEOUT_S = 900  # --measure: how long a process waits for the others (loading the model)


def split_episodes(path: Path, style: str, digest: Any = None) -> list:
    """The episodes of one data split: an episodes file as written, a BabyAI dataset's records as
    episodes in prompt ``style`` (the same prompts ``Scorer.score_dataset`` reads). ``digest`` (a
    hashlib object) receives the bytes as read, so a scores header vouches for exactly those."""
    from cofine.episodes import is_episodes_file, read_episodes
    from cofine.prompts import episodes_from_records

    if is_episodes_file(path):
        return read_episodes(path, digest)
    return episodes_from_records(read_jsonl(path, digest=digest), style)


def _first_records(spec: dict, n: int) -> list[dict]:
    """The first ``n`` scenario records of a BabyAI data sub-run's spec, as the sweep will generate them
    (generation is deterministic): what ``--plan`` counts and times."""
    from cofine.envs import generate_dataset

    records, _ = generate_dataset(spec["distribution"], spec["split"], min(spec["n"], n), seed=spec["seed"],
                                  families=spec["families"], workers=1, horizon_cap=spec["horizon_cap"],
                                  progress=False, expert=spec.get("expert", DEFAULT_EXPERT))
    return records


def train_overrides(spec: dict, data_dir: Path, runtime: dict) -> list[str]:
    """Dotted overrides of ``TrainConfig`` for one training sub-run (experiment's ``train`` + its own keys)."""
    user = {**flatten_dict(spec["train"]), **flatten_dict(spec.get("train_extra") or {})}
    for key in user:
        if key in RESERVED_TRAIN_KEYS:
            raise CofineError(
                f"config key 'train.{key}' is set by the experiment for every run; use '{RESERVED_TRAIN_KEYS[key]}'"
            )
    own: dict[str, Any] = {
        "model.name": spec["model"],
        "model.dtype": spec["dtype"] or "auto",
        "model.device": runtime.get("device"),
        "data.train": str(data_dir / "train.jsonl"),
        "data.cal": str(data_dir / f"{spec.get('cal', 'cal')}.jsonl"),
        "data.style": spec["style"],
        "optim.seed": spec["seed"],
        "method.name": spec["method"],
        "conformal.alpha": spec["alpha"],
        "progress": bool(runtime.get("progress", True)),
        "threads": runtime.get("threads"),
        "prefix_cache": str(data_dir.parent / PREFIX_DIR),
    }
    if spec.get("share_prefix"):
        own["model.share_prefix"] = True
    if spec.get("labels"):  # a methods.labels kind besides the paper's
        own["labels"] = spec["labels"]
    if spec.get("init"):  # fork from this seed's warm start (warm_start.enabled)
        own["init_adapter"] = str(data_dir.parent / spec["init"])
    if spec["lambda"] is not None:
        own["method.lambda"] = spec["lambda"]
    return as_overrides({**user, **own})


@dataclass(frozen=True)
class MeasureTask:
    """What one ``--plan --measure`` process times: the model as the run loads it, the sample scenarios'
    records, and the scoring settings of the run."""

    model: Any
    device: str | None
    dtype: str | None
    records: list[dict]
    style: str
    batch_size: int
    share_prefix: bool
    top_layers: int | None


def time_prompts(task: MeasureTask, barrier: Any = None) -> dict[str, float]:
    """Seconds per prompt of ``task``'s prompts through the whole model (``prompt``) and, with
    ``top_layers``, through those layers on cached h_N (``prompt_top``), after a warm-up; ``prompts`` is
    their number. With a ``barrier`` (processes timing at once) every timed pass starts when all are
    ready, so they overlap as concurrent sub-runs do."""
    import tempfile
    import time

    from cofine.prompts import episodes_from_records
    from cofine.scoring import Scorer, load_model
    from cofine.scoring.layers import split_of

    episodes = episodes_from_records(task.records, task.style)
    n = sum(len(e.steps) for e in episodes)
    loaded = load_model(task.model, device=task.device, dtype=task.dtype)

    def seconds_per_prompt(scorer: Scorer) -> float:
        if barrier is not None:
            barrier.wait(timeout=BARRIER_TIMEOUT_S)
        t0 = time.perf_counter()
        scorer.score_episodes(episodes)
        return (time.perf_counter() - t0) / n

    whole = Scorer(loaded, batch_size=task.batch_size, progress=False, share_prefix=task.share_prefix)
    whole.score_episodes(episodes[:1])  # warm-up: first-call allocations and kernel choices
    measured = {"prompts": float(n), "prompt": seconds_per_prompt(whole)}
    if task.top_layers is not None:
        with tempfile.TemporaryDirectory(prefix="cofine-measure-") as tmp:
            cached = Scorer(loaded, batch_size=task.batch_size, progress=False,
                            prefix_split=split_of(loaded.model, task.top_layers), prefix_dir=tmp,
                            share_prefix=task.share_prefix)
            cached.score_episodes(episodes)  # fills the cache: the frozen layers once
            measured["prompt_top"] = seconds_per_prompt(cached)
    return measured


class RealStages:
    """Executes sub-runs with the project's layers (implements ``sweep.Stages``)."""

    def __init__(self, cfg: ExperimentConfig) -> None:
        self.cfg = cfg
        parallel = cfg.runtime.parallel
        self.runtime = {
            "device": cfg.runtime.device,
            # P processes' bars would interleave; Ray workers' output does not reach this terminal
            "progress": cfg.runtime.progress and parallel == 1 and cfg.runtime.backend == "local",
            "workers": cfg.runtime.workers,
            "batch_size": cfg.runtime.score_batch_size,
            "threads": threads_per_process(cfg.runtime.threads, parallel),
        }
        set_threads(self.runtime["threads"])

    def worker_init(self) -> None:
        set_threads(self.runtime["threads"])

    def machine(self) -> str:
        return machine_description()

    # ------------------------------------------------------------ planning helpers

    def train_config(self, spec: dict, out: Path):
        from cofine.training.config import load_train_config

        try:
            return load_train_config(None, train_overrides(spec, out / "data", self.runtime))
        except CofineError as e:  # the training layer names its keys without the experiment's "train." prefix
            raise CofineError(
                f"experiment key train.*: {e} (set it as train.<key> in the YAML or overrides)"
            ) from None

    def mean_steps(self, subrun: SubRun) -> float:
        """Mean expert steps per scenario of a data sub-run, over its first :data:`PLAN_SAMPLE` scenarios
        (generation is deterministic, so they are the ones the sweep will generate; about a second)."""
        s = subrun.spec
        if s["distribution"] == "textworld":
            from cofine.textworld import generate_textworld

            lines, _ = generate_textworld(s["split"], min(s["n"], PLAN_SAMPLE_TEXTWORLD), seed=s["seed"],
                                          challenges=s["families"], workers=self.runtime["workers"],
                                          horizon_cap=s["horizon_cap"], progress=False)
            return sum(len(line["steps"]) for line in lines) / len(lines)
        records = _first_records(s, PLAN_SAMPLE)
        return sum(len(r["actions"]) for r in records) / len(records)

    def measure_costs(self, subruns: list[SubRun], costs: dict[str, float]) -> tuple[dict[str, float], str]:
        """``--plan --measure``: the cost row ``costs`` with ``prompt`` (the whole model) and, with
        ``train.lora.top_layers``, ``prompt_top`` (the adapted layers on cached h_N) timed on this machine,
        on the prompts of the first :data:`PLAN_MEASURE` cal scenarios, after a warm-up, ``share_prefix`` as
        the run has it. As the sweep runs ``runtime.parallel`` sub-runs at a time, that many processes
        with the threads one sub-run gets time the prompts at once (:func:`time_prompts`: they share the
        caches and memory bandwidth as the sub-runs do) and the mean is taken. Training is not timed:
        ``example`` and ``example_top`` are the row's, scaled by the same ratios. Returns the costs and
        what was measured."""
        import functools
        import multiprocessing
        from concurrent.futures import FIRST_EXCEPTION, wait

        from cofine.workers import worker_pool

        cal = next(s for s in subruns if s.kind == "data" and s.spec.get("split") == "cal")
        s = cal.spec
        if s["distribution"] == "textworld":
            raise CofineError("--measure times BabyAI prompts; a TextWorld plan uses the a-priori row "
                              "(drop --measure)")
        model = next(x.spec for x in subruns if "model" in x.spec)
        task = MeasureTask(model=model["model"], device=self.runtime["device"], dtype=model["dtype"],
                           records=_first_records(s, PLAN_MEASURE), style=self.cfg.style,
                           batch_size=self.runtime["batch_size"], share_prefix=self.cfg.share_prefix,
                           top_layers=train_value(self.cfg, "lora.top_layers"))
        at_once = max(1, self.cfg.runtime.parallel)
        if at_once == 1:
            results = [time_prompts(task)]
        else:
            with multiprocessing.Manager() as manager, \
                    worker_pool(at_once, functools.partial(set_threads, self.runtime["threads"])) as pool:
                barrier = manager.Barrier(at_once)
                futures = [pool.submit(time_prompts, task, barrier) for _ in range(at_once)]
                done, _ = wait(futures, return_when=FIRST_EXCEPTION)
                for f in done:  # a failed process: its error, and the others (at the barrier) are stopped
                    if f.exception() is not None:
                        raise f.exception()
                results = [f.result() for f in futures]
        n = int(results[0]["prompts"])
        measured = {k: sum(r[k] for r in results) / len(results) for k in results[0] if k != "prompts"}
        ratio = measured["prompt"] / costs["prompt"]
        ratio_top = measured["prompt_top"] / costs["prompt_top"] if "prompt_top" in measured else ratio
        out = {**costs, **measured, "example": costs["example"] * ratio, "example_top": costs["example_top"] * ratio_top}
        what = ", ".join(f"{k} {v:.3f} s" for k, v in measured.items())
        threads = self.runtime["threads"] or "torch's default"
        return out, (f"measured here on {n} prompts of {len(task.records)} cal scenarios, {at_once} process(es) "
                     f"at once as the sweep runs them, {threads} thread(s) each: {what}; training examples "
                     f"scaled from the row by the same ratio ({ratio:.2f}x)")

    def train_examples(self, spec: dict, out: Path, steps: float) -> tuple[int, int]:
        """(training examples, δ recalibrations) of a training sub-run, from its resolved TrainConfig and the
        training split's ``steps`` per scenario."""
        t = self.train_config(spec, out)
        per_epoch = t.optim.steps_per_epoch
        if per_epoch is None:  # one pass over the phase's pool: ~ one family's pairs + retained ones
            pairs = self.cfg.data.n_train * steps
            c = t.curriculum
            if c.enabled:
                pairs = pairs / len(c.families) + sum(c.retain) / len(c.retain)
            per_epoch = math.ceil(pairs / t.optim.batch_size)
        return t.optim.epochs * per_epoch * t.optim.batch_size, math.ceil(t.optim.epochs / t.conformal.K)

    def check(self, subruns: list[SubRun], out: Path) -> None:
        """Validate every training config and the model before anything runs (unknown train.* keys, a
        missing model path fail before the run folder is claimed)."""
        from cofine.scoring import check_model

        for subrun in subruns:
            if subrun.kind == "train":
                self.train_config(subrun.spec, out)
        for model in sorted({subrun.spec["model"] for subrun in subruns if subrun.kind == "score"}, key=str):
            check_model(model)

    # ------------------------------------------------------------ execution

    def __call__(self, subrun: SubRun, out: Path) -> dict:
        return {"data": self.data, "train": self.train, "score": self.score}[subrun.kind](subrun, out)

    def data(self, subrun: SubRun, out: Path) -> dict:
        from cofine.envs import generate_dataset

        s = subrun.spec
        if "prefix_of" in s:
            return self._prefix(s, out)
        if "subset_of" in s:  # the first n scenarios of another split (families are interleaved)
            from cofine.episodes import is_episodes_file

            source = out / "data" / f"{s['subset_of']}.jsonl"
            head = 1 if is_episodes_file(source) else 0  # an episodes file keeps its header line
            src = read_jsonl(source)[: s["n"] + head]
            path = out / "data" / f"{subrun.name}.jsonl"
            write_jsonl(path, src)
            return {"path": str(path.relative_to(out)), "n": len(src) - head}
        path = out / "data" / f"{subrun.name}.jsonl"
        if s["distribution"] == "textworld":
            from cofine.textworld import generate_textworld, write_textworld_episodes

            lines, stats = generate_textworld(s["split"], s["n"], seed=s["seed"], challenges=s["families"],
                                              workers=self.runtime["workers"], horizon_cap=s["horizon_cap"],
                                              progress=self.runtime["progress"])
            write_textworld_episodes(path, lines, overwrite=True)
            return {"path": str(path.relative_to(out)), "n": len(lines), "stats": stats}
        records, stats = generate_dataset(
            s["distribution"],
            s["split"],
            s["n"],
            seed=s["seed"],
            families=s["families"],
            workers=self.runtime["workers"],
            horizon_cap=s["horizon_cap"],
            progress=self.runtime["progress"],
            expert=s.get("expert", DEFAULT_EXPERT),
        )
        write_jsonl(path, records)
        return {"path": str(path.relative_to(out)), "n": len(records), "stats": stats}

    def train(self, subrun: SubRun, out: Path) -> dict:
        from cofine.training import train

        run_dir = out / "runs" / subrun.name
        resume = run_dir.is_dir() and any(run_dir.iterdir())
        final = Path(train(self.train_config(subrun.spec, out), run_dir, resume=resume))
        meta = read_json_object(final / "adapter" / "cofine_adapter.json", "adapter metadata",
                                fix=f"delete {run_dir} to train {subrun.name} again")
        return {"run_dir": str(run_dir.relative_to(out)), "resumed": resume, "delta": meta.get("delta")}

    def score(self, subrun: SubRun, out: Path) -> dict:
        from cofine.conformal import identity_mismatch
        from cofine.episodes import is_episodes_file
        from cofine.scores_file import read_scores, write_scores
        from cofine.scoring import Scorer, load_model, scores_header
        from cofine.scoring.results import episode_rows

        s = subrun.spec
        adapter = str(out / s["adapter"]) if s["adapter"] else None
        loaded = load_model(s["model"], adapter=adapter, device=self.runtime["device"], dtype=s["dtype"])
        split = self._prefix_split(loaded)
        scorer = Scorer(
            loaded,
            batch_size=self.runtime["batch_size"],
            progress=self.runtime["progress"],
            prefix_split=split,
            prefix_dir=str(out / PREFIX_DIR) if split else None,
            share_prefix=bool(s.get("share_prefix")),
        )
        done = {}
        for split in s["splits"]:
            path = out / "scores" / subrun.name / f"{split}.jsonl"
            data_path = out / "data" / f"{split}.jsonl"
            style = None if is_episodes_file(data_path) else s["style"]  # episodes hold their prompts
            if path.is_file():  # written atomically by an interrupted earlier attempt: reuse if same model
                want = {"model": loaded.identity, "adapter": loaded.adapter_identity, "prompt_style": style}
                if not identity_mismatch(read_scores(path)[0], want):
                    done[split] = str(path.relative_to(out))
                    continue
            read_digest = hashlib.sha256()  # of the bytes scored, whatever the file holds later
            episodes = split_episodes(data_path, s["style"], read_digest)
            probs = scorer.score_episodes(episodes)
            header = scores_header(loaded, style, data_path, str(data_path.relative_to(out)),
                                   dataset_sha256=read_digest.hexdigest())
            write_scores(path, header, episode_rows(episodes, probs), overwrite=True)
            done[split] = str(path.relative_to(out))
        return {"model": loaded.identity, "adapter": loaded.adapter_identity, "files": done}

    def _prefix(self, s: dict, out: Path) -> dict:
        """Fill out/prefix-cache with h_N of every prompt of a split (the frozen layers, once)."""
        from cofine.scoring import encode_prompts, load_model
        from cofine.scoring.layers import split_of
        from cofine.scoring.prefix import prefix_rows

        loaded = load_model(s["model"], device=self.runtime["device"], dtype=s["dtype"])
        split = split_of(loaded.model, s["top_layers"])
        episodes = split_episodes(out / "data" / f"{s['prefix_of']}.jsonl", s["style"])
        prompts = [step.prompt for e in episodes for step in e.steps]
        seqs = encode_prompts(loaded.tokenizer, prompts, loaded.answer_prefix)
        prefix_rows(loaded, seqs, split, out / PREFIX_DIR, self.runtime["batch_size"], bool(s.get("share_prefix")))
        return {"prompts": len(seqs), "split": split, "cache": PREFIX_DIR}

    def _prefix_split(self, loaded) -> int:
        """N of the shared prefix cache: the lowest layer a fine-tuned adapter changes; for the pre-trained
        model the N the experiment's training uses (so every model reuses its cal/val/ood activations)."""
        from cofine.scoring.layers import split_of
        from cofine.scoring.prefix import adapter_split

        if loaded.adapter_identity is not None:
            return adapter_split(loaded)
        return split_of(loaded.model, train_value(self.cfg, "lora.top_layers"))

