"""Algorithm 2 (CoFineLLM): LoRA fine-tuning with δ from Algorithm 1 recomputed every K epochs.

``train(cfg, out_dir)`` runs UA, CoFine or UI (they differ only in the loss, §4.1 "Baselines") with
the same loop: seeded random mini-batches of step pairs from the curriculum's current pool, Adam on
the fp32 LoRA weights, δ = ComputeConformalThreshold(g, M_cal, 1 − α) at epochs 1, K+1, 2K+1, ...
One process or data-parallel under ``accelerate launch`` (DDP): every rank takes its slice of the
same global mini-batch, so the result does not depend on the number of processes.
"""

from __future__ import annotations

import copy
import dataclasses
import math
import shutil
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch

from cofine.config import to_dict
from cofine.errors import CofineError
from cofine.io import atomic_write_json, sha256_file, write_jsonl
from cofine.scoring.layers import num_layers, pad_hidden, split_of
from cofine.scoring.options import row_option_ids
from cofine.scoring.prefix import open_prefix_cache
from cofine.training import checkpoint as ckpt
from cofine.training.config import TrainConfig, validate
from cofine.training.curriculum import build_pools, make_phases, phase_at, unscheduled_families
from cofine.training.data import (
    StepPairs,
    build_pairs,
    collate,
    epoch_batches,
    read_split,
    steps_in_epoch,
)
from cofine.training.lora import (
    OptionHead,
    add_lora,
    autocast,
    load_init_adapter,
    load_trainable_state,
    lr_factor,
    trainable_state,
)
from cofine.training.losses import make_loss

TERM_KEYS = ("loss", "ce", "cp", "ui", "in_set", "set_size", "singleton", "acc")
CAL_KEYS = ("top1_step_accuracy", "set_size", "help_rate", "coverage", "verification_rate", "empty_step_rate")


def _accelerator(cfg: TrainConfig):
    from accelerate import Accelerator

    # cpu=True is what makes accelerate join a multi-process CPU (gloo) group under `accelerate launch`
    cpu = (cfg.model.device or "").startswith("cpu") or not torch.cuda.is_available()
    return Accelerator(cpu=cpu)


def _load(cfg: TrainConfig, device: str):
    from cofine.scoring import load_model

    dtype = None if cfg.model.dtype == "auto" else cfg.model.dtype
    return load_model(cfg.model.name, device=cfg.model.device or device, dtype=dtype)


def _encode(loaded):
    from cofine.scoring import check_lengths, encode_prompts

    def encode(prompts: list[str], ks: list[int]) -> list[list[int]]:
        ids = encode_prompts(loaded.tokenizer, prompts, [loaded.prefix_for(k) for k in ks])
        check_lengths([len(s) for s in ids], loaded.max_length, source="training prompt")
        return ids

    return encode


def calibrate_delta(loaded, episodes: list, cfg: TrainConfig, accel, prefix=None,
                    optimal: list | None = None) -> tuple[Any, dict]:
    """Algorithm 1 on M_cal with the current parameters (eval mode); batches sharded over the ranks.

    The scorer's batch plan does not depend on the number of processes, so δ does not either. With
    ``optimal`` (per scenario an (H, K) bool O(t), labels: optimal_set) a step's score is its best optimal
    action's, max_{a∈O(t)} p_a, so δ is the one at which C(t) holds an optimal action (the CoFine gate's
    meaning); the logged metrics stay those of the expert's action.
    """
    from cofine.conformal import calibrate, calibrate_scores, evaluate_sets
    from cofine.scoring import Scorer, Shard
    from cofine.scoring.layers import split_of

    was_training = loaded.model.training
    loaded.model.eval()
    shard = Shard(accel.process_index, accel.num_processes)
    split = split_of(loaded.model, cfg.lora.top_layers)
    scorer = Scorer(
        loaded,
        batch_size=cfg.conformal.batch_size,
        progress=cfg.progress,
        shard=shard,
        prefix_split=split,
        prefix_dir=cfg.prefix_cache,
        prefix_cache=prefix,  # the run's open cache: its chunks are not re-read and re-hashed every δ
        share_prefix=cfg.model.share_prefix,
    )
    probs = scorer.score_episodes(episodes)  # list of (H_i, K_i)
    loaded.model.train(was_training)
    actions = [np.asarray(e.answers) for e in episodes]
    if optimal is None:
        cal = calibrate(probs, actions, cfg.conformal.alpha)  # k > D: _setup already warned (warn_small_cal)
    else:
        worst = [float(np.where(o, p, -np.inf).max(axis=1).min()) for p, o in zip(probs, optimal, strict=True)]
        cal = calibrate_scores(np.asarray(worst), cfg.conformal.alpha)
    metrics = evaluate_sets(probs, actions, cal.delta)
    return cal, {k: metrics[k] for k in CAL_KEYS}


def _check_finite(loss: torch.Tensor, accel, epoch: int, step: int, run_dir: Path, last: int) -> None:
    bad = (~torch.isfinite(loss.detach())).float()
    if accel.num_processes > 1:
        bad = accel.reduce(bad, reduction="sum")
    if bad.item() > 0:
        kept = f"the last good checkpoint (epoch {last}) is kept in {run_dir / ckpt.CKPT_DIR}" if last else "no checkpoint was written yet"
        raise CofineError(
            f"training loss became NaN/inf at epoch {epoch}, step {step}; {kept}; lower optim.lr or set "
            "optim.max_grad_norm, then start a new run (or --resume after fixing the data)"
        )


def _run_epoch(run: _Run, batches: np.ndarray, bar, epoch: int) -> dict[str, float]:
    """The mini-batch updates of one epoch over ``batches`` (S, B); returns mean loss terms."""
    accel, loaded, cfg = run.accel, run.loaded, run.cfg
    rank, world = accel.process_index, accel.num_processes
    b = batches.shape[1] // world
    sums = torch.zeros(len(TERM_KEYS), dtype=torch.float64)
    pad = loaded.tokenizer.pad_token_id or 0
    run.head.train()
    first = sum(run.n_steps[e] for e in range(1, epoch))  # global index of this epoch's first step
    total = sum(run.n_steps.values())
    for step, gidx in enumerate(batches, 1):
        mine = gidx[rank * b : (rank + 1) * b]
        if run.hidden is not None:  # cached h_N of the frozen layers: run the top layers only
            inputs, mask = pad_hidden([run.hidden[i] for i in mine], accel.device)  # (b, T, H), (b, T)
            y = torch.as_tensor(run.pairs.targets[mine], dtype=torch.long, device=accel.device)  # (b,)
        else:
            inputs, mask, y = collate(run.pairs, mine, pad, accel.device)
        option_ids = row_option_ids(loaded, run.pairs.ks(mine))  # (K,), or (b, K) when the batch's K differ
        with autocast(accel.device, loaded.dtype):
            logits = run.head(inputs, mask, option_ids)  # (b, K)
        if run.pairs.optimal is None:
            loss, terms = run.loss_fn(logits, y, run.delta)
        else:  # labels: optimal_set
            opt = torch.as_tensor(run.pairs.optimal[mine], dtype=torch.bool, device=accel.device)  # (b, K)
            loss, terms = run.loss_fn(logits, y, run.delta, optimal=opt)
        _check_finite(loss, accel, epoch, step, run.run_dir, run.epoch)
        accel.backward(loss)
        if cfg.optim.max_grad_norm:
            accel.clip_grad_norm_(run.head.parameters(), cfg.optim.max_grad_norm)
        factor = lr_factor(first + step - 1, total, cfg.optim.warmup_steps, cfg.optim.schedule)
        for group in run.optimizer.param_groups:
            group["lr"] = cfg.optim.lr * factor
        run.optimizer.step()
        run.optimizer.zero_grad(set_to_none=True)
        terms = {"loss": loss.detach(), **terms}
        sums += torch.tensor([float(terms.get(k, math.nan)) for k in TERM_KEYS], dtype=torch.float64)
        if bar is not None:
            bar.update(batches.shape[1])
            bar.set_postfix(loss=f"{terms['loss'].item():.3f}", delta=f"{run.delta:.3f}", refresh=False)
    means = sums / len(batches)
    if world > 1:
        means = accel.reduce(means.to(accel.device), reduction="mean").cpu()
    return {k: float(v) for k, v in zip(TERM_KEYS, means.tolist(), strict=True) if not math.isnan(v)}


def _save_adapter(run_dir: Path, model, meta: dict) -> None:
    """Final peft adapter + cofine_adapter.json, written to a temp folder and renamed into place."""
    final = run_dir / "adapter"
    tmp = run_dir / ".adapter.tmp"
    shutil.rmtree(tmp, ignore_errors=True)
    model.save_pretrained(str(tmp))
    atomic_write_json(tmp / "cofine_adapter.json", meta)
    shutil.rmtree(final, ignore_errors=True)
    tmp.rename(final)


def _calibration_record(cal, cal_metrics: dict, loaded, cfg: TrainConfig, adapter_identity: str | None,
                        cal_sha256: str) -> dict:
    """calibration.json in the CALIB.json format of docs/contracts.md (δ computed on M_cal, no scores file;
    ``cal_sha256`` is that of the bytes δ was computed from)."""
    from cofine.conformal import calibration_record

    identity = {
        "model": loaded.identity,
        "adapter": adapter_identity,
        "prompt_style": cfg.data.style,
        "dataset": cfg.data.cal,
        "dataset_sha256": cal_sha256,
    }
    return calibration_record(cal, identity, None, cal_metrics=cal_metrics)


@dataclass
class _Run:
    """Everything one training run holds between epochs."""

    cfg: TrainConfig
    run_dir: Path
    accel: Any
    loaded: Any  # LoadedModel whose .model is the PeftModel
    head: Any  # OptionHead (DDP-wrapped under a multi-process launch)
    optimizer: Any
    loss_fn: Any
    pairs: StepPairs
    phases: list
    pools: list
    cal_records: list  # M_cal as episodes
    n_steps: dict[int, int]
    cal_optimal: list | None = None  # O(t) of M_cal per scenario (labels: optimal_set)
    cal_sha256: str = ""  # of the M_cal bytes cal_records were read from
    epoch: int = 0  # last finished epoch
    delta: float | None = None
    log: list[dict] = field(default_factory=list)
    last_plot: float = 0.0  # 0 = not plotted by this process yet
    started: float = field(default_factory=time.monotonic)
    split: int = 0  # N: layers below are frozen and their output cached (lora.top_layers)
    hidden: list | None = None  # (T_i, H) h_N of every training pair when split > 0
    prefix: Any = None  # the open PrefixCache (split > 0), shared with every δ of the run


def _setup(cfg: TrainConfig, run_dir: Path, resume: bool, overwrite: bool, accel) -> _Run:
    """Load and check every input, then open the run directory and restore the last checkpoint."""
    from cofine.prompts import check_style

    check_style(cfg.data.style)
    sets = cfg.labels == "optimal_set"  # O(t) per scenario, read (and refused) before the model loads
    train_data = read_split(cfg.data.train, "data.train", cfg.data.style, sets)
    cal_data = read_split(cfg.data.cal, "data.cal", cfg.data.style, sets)
    train_records, cal_records = train_data.episodes, cal_data.episodes
    train_optimal, cal_optimal = train_data.optimal, cal_data.optimal
    phases = make_phases(cfg.curriculum)  # each pair's family is its episode's group, as in build_pairs
    step_groups = [e.group for e in train_records for _ in e.steps]
    pools = build_pools(phases, step_groups, cfg.optim.seed, source=str(cfg.data.train))
    b_global, world = cfg.optim.batch_size, accel.num_processes
    if b_global % world:
        raise CofineError(f"optim.batch_size {b_global} is not divisible by the {world} processes; pick a multiple")
    loss_fn = make_loss(cfg.method.name, cfg.method.lam, cfg.method.psi, cfg.method.temperature, cfg.method.beta)
    loaded = _load(cfg, str(accel.device))
    ckpt.seed_everything(cfg.optim.seed)
    split = split_of(loaded.model, cfg.lora.top_layers)
    layers = list(range(split, num_layers(loaded.model))) if split else None
    model = add_lora(
        loaded.model, cfg.lora.r, cfg.lora.alpha, cfg.lora.dropout, cfg.lora.targets, cfg.optim.seed, layers
    )
    if cfg.init_adapter:
        load_init_adapter(model, cfg.init_adapter, loaded.identity, layers)
    loaded = dataclasses.replace(loaded, model=model)
    pairs = build_pairs(train_records, _encode(loaded))
    if train_optimal is not None:
        pairs.optimal = np.concatenate(train_optimal)
    for k in set(pairs.ks(np.arange(len(pairs)))) | {k for e in cal_records for k in e.num_options}:
        loaded.ids_for(k)  # a K the model's labels cannot take fails before any step
    if accel.is_main_process:  # k > D at this α: δ = 0, full sets, the CP term is always on
        ckpt.warn_small_cal(len(cal_records), cfg.conformal.alpha, str(cfg.data.cal))
    if accel.is_main_process and (extra := unscheduled_families(phases, pairs.families)):
        print(f"cofine train: note: families {extra} in {cfg.data.train} are in no curriculum phase; not trained")
    meta = {"base_model": loaded.identity, **_data_meta(cfg, {"train": train_data.sha256, "cal": cal_data.sha256})}
    _main_only(accel, lambda: _open_run_dir(run_dir, to_dict(cfg), meta, resume, overwrite))
    optimizer = torch.optim.Adam([p for p in model.parameters() if p.requires_grad], lr=cfg.optim.lr)
    saved = ckpt.load_checkpoint(run_dir) if resume else None
    if saved is not None:
        load_trainable_state(model, saved["trainable"], str(run_dir / ckpt.CKPT_DIR))
        optimizer.load_state_dict(saved["optimizer"])
        ckpt.set_rng_state(saved["state"]["rng"], saved["torch_rng"])
    head, optimizer = accel.prepare(OptionHead(model, loaded.option_ids, split), optimizer)
    n_steps = {
        e: steps_in_epoch(len(pools[phase_at(phases, e).index]), b_global, cfg.optim.steps_per_epoch)
        for e in range(1, cfg.optim.epochs + 1)
    }
    run = _Run(cfg, run_dir, accel, loaded, head, optimizer, loss_fn, pairs, phases, pools, cal_records, n_steps,
               cal_optimal=cal_optimal, cal_sha256=cal_data.sha256)
    if split:
        run.split = split  # h_N of every training pair from the frozen layers 0..N−1, cached
        run.prefix = open_prefix_cache(loaded, split, cfg.prefix_cache, cfg.model.share_prefix)
        pad = loaded.tokenizer.pad_token_id or 0
        run.hidden = run.prefix.rows(
            loaded.model, pairs.input_ids, split, device=loaded.device, batch_size=cfg.conformal.batch_size, pad_id=pad
        )
    if saved is not None:
        run.epoch, run.delta, run.log = saved["state"]["epoch"], saved["state"]["delta"], saved["state"]["log"]
    return run


def _epoch(run: _Run, epoch: int, bar) -> None:
    """Alg. 2 for one epoch: δ every K epochs (line 5), then the mini-batch updates (lines 4, 6-8)."""
    cfg = run.cfg
    phase = phase_at(run.phases, epoch)
    rec: dict[str, Any] = {"epoch": epoch, "phase": phase.index + 1, "family": phase.family}
    t0 = time.perf_counter()
    if run.delta is None or (epoch - 1) % cfg.conformal.K == 0:
        cal, rec["cal"] = calibrate_delta(run.loaded, run.cal_records, cfg, run.accel, run.prefix, run.cal_optimal)
        run.delta = cal.delta
    t1 = time.perf_counter()
    pool = run.pools[phase.index]
    balanced = run.pairs.targets if cfg.optim.sampling == "balanced" else None
    batches = epoch_batches(pool, run.n_steps[epoch], cfg.optim.batch_size, cfg.optim.seed, epoch, balanced)  # (S, B)
    terms = _run_epoch(run, batches, bar, epoch)
    secs = time.perf_counter() - t1
    rec.update(delta=run.delta, pool=len(pool), steps=len(batches), examples=int(batches.size))
    rec.update(terms)
    rec["train_acc"] = rec.pop("acc")
    rec.update(seconds=round(secs, 3), cal_seconds=round(t1 - t0, 3), examples_per_s=round(batches.size / secs, 3))
    run.log.append(rec)
    run.epoch = epoch


def _save(run: _Run) -> None:
    """Per-epoch checkpoint, log.jsonl and curves.png at the last epoch and once a minute before it (a
    run of a few seconds, as every smoke model, draws it once)."""
    if run.accel.is_main_process:
        state = {"delta": run.delta, "log": run.log}
        model = run.loaded.model
        ckpt.save_checkpoint(run.run_dir, run.epoch, trainable_state(model), run.optimizer.state_dict(), state)
        write_jsonl(run.run_dir / "log.jsonl", run.log)
        if run.epoch == run.cfg.optim.epochs or time.monotonic() - (run.last_plot or run.started) > 60:
            _plot(run.log, run.run_dir, run.cfg)
            run.last_plot = time.monotonic()
    run.accel.wait_for_everyone()


def _progress(run: _Run):
    if not (run.accel.is_main_process and run.cfg.progress):
        return None
    from tqdm import tqdm

    b = run.cfg.optim.batch_size
    total = sum(run.n_steps.values()) * b
    done = sum(run.n_steps[e] for e in range(1, run.epoch + 1)) * b
    return tqdm(total=total, initial=done, unit="ex", desc=f"train {run.cfg.method.name}", dynamic_ncols=True)


def train(
    cfg: TrainConfig, out_dir: str | Path, resume: bool = False, overwrite: bool = False, stop_after: int | None = None
) -> Path:
    """Run Algorithm 2 into ``out_dir`` and return it; see docs/training.md for the run layout.

    ``resume`` continues from the last checkpoint (a finished run is returned as is); ``overwrite``
    replaces an existing run; ``stop_after`` stops cleanly after that epoch's checkpoint (time-boxed
    jobs, tests) so that a later ``resume`` finishes the run. Every input is checked before the run
    directory is touched.
    """
    cfg = validate(copy.deepcopy(cfg))
    run_dir = Path(out_dir)
    if resume and ckpt.is_complete(run_dir):
        ckpt.prepare_run_dir(run_dir, to_dict(cfg), _data_meta(cfg), resume=True, overwrite=False)  # config + data
        return run_dir
    if cfg.threads:
        torch.set_num_threads(cfg.threads)
    accel = _accelerator(cfg)
    run = _setup(cfg, run_dir, resume, overwrite, accel)
    bar = _progress(run)
    try:
        for epoch in range(run.epoch + 1, cfg.optim.epochs + 1):
            _epoch(run, epoch, bar)
            _save(run)
            if stop_after is not None and stop_after <= epoch < cfg.optim.epochs:
                return run_dir
    finally:
        if bar is not None:
            bar.close()
    final, final_metrics = calibrate_delta(run.loaded, run.cal_records, cfg, accel, run.prefix)
    if accel.is_main_process:
        if run.last_plot == 0.0 and run.log:
            _plot(run.log, run_dir, cfg)
        _finish(run_dir, run.loaded, cfg, final, final_metrics, run.log, run.cal_sha256)
    accel.wait_for_everyone()
    return run_dir


def _adapted_layers(model, cfg: TrainConfig) -> list[int] | None:
    """The decoder layers the adapter changes (None = every layer): a scorer may reuse cached h_N for N ≤ min."""
    from cofine.scoring.layers import num_layers, split_of

    split = split_of(model, cfg.lora.top_layers)
    return list(range(split, num_layers(model))) if split else None


def _main_only(accel, fn) -> None:
    """Run ``fn`` on the main process; a CofineError there is raised on every rank (no DDP hang)."""
    from accelerate.utils import broadcast_object_list

    msg = None
    if accel.is_main_process:
        try:
            fn()
        except CofineError as e:
            msg = str(e)
    if accel.num_processes > 1:
        msg = broadcast_object_list([msg])[0]
    if msg:
        raise CofineError(msg)


def _data_meta(cfg: TrainConfig, read: dict[str, str] | None = None) -> dict[str, str]:
    """The datasets' identity (sha256 of M_train and M_cal) that a --resume must match: ``read`` holds
    the digests of the bytes the run was set up from, else the files are hashed as they are now."""
    out = {}
    for k in ("train", "cal"):
        path = getattr(cfg.data, k)
        if read is not None:
            out[f"{k}_sha256"] = read[k]
            continue
        if path is None or not Path(path).is_file():
            raise CofineError(f"data.{k} dataset {path} does not exist; pass the dataset the run was trained on")
        out[f"{k}_sha256"] = sha256_file(path)
    if cfg.init_adapter:  # the warm start's identity is its weights, not its path
        weights = Path(cfg.init_adapter) / "adapter_model.safetensors"
        if not weights.is_file():
            raise CofineError(f"init_adapter {cfg.init_adapter} has no adapter_model.safetensors; pass a finished run's adapter/")
        out["init_adapter_sha256"] = sha256_file(weights)
    return out


def _open_run_dir(run_dir: Path, cfg_dict: dict, meta: dict, resume: bool, overwrite: bool) -> None:
    ckpt.prepare_run_dir(run_dir, cfg_dict, meta, resume, overwrite)
    run_dir.mkdir(parents=True, exist_ok=True)
    ckpt.write_run_files(run_dir, cfg_dict, meta)


def _plot(log: list[dict], run_dir: Path, cfg: TrainConfig) -> None:
    from cofine.training.plots import plot_curves

    plot_curves(log, run_dir / "curves.png", title=f"{cfg.method.name} λ={cfg.method.lam:g}")


def _finish(run_dir: Path, loaded, cfg: TrainConfig, final, final_metrics: dict, log: list[dict],
            cal_sha256: str) -> None:
    """Write the final adapter and calibration.json (both present = the run is complete)."""
    from cofine.scoring.adapter_file import adapter_identity

    meta = {
        "base_model": loaded.identity,
        "delta": final.delta,
        "alpha": cfg.conformal.alpha,
        "method": cfg.method.name,
        "lambda": cfg.method.lam,
        "epochs": len(log),
        "adapted_layers": _adapted_layers(loaded.model, cfg),
        "calibration": final.to_dict(),
        "run_config": to_dict(cfg),
    }
    _save_adapter(run_dir, loaded.model, meta)
    record = _calibration_record(final, final_metrics, loaded, cfg, adapter_identity(run_dir / "adapter"), cal_sha256)
    atomic_write_json(run_dir / "calibration.json", record)
