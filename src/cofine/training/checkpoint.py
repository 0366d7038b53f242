"""Atomic per-epoch checkpoints and the run directory's bookkeeping (config, versions, resume checks).

Layout of ``RUN/checkpoint/``: one folder ``epoch-NNNN/`` per saved epoch (``trainable.pt`` adapter
tensors, ``optimizer.pt``, ``rng.pt`` torch RNG, ``state.json`` = epoch, δ, log, python/numpy RNG) and
``latest.json`` naming the newest complete one. A folder is written under a temp name, renamed into
place, and only then does ``latest.json`` (atomic replace) point at it; older folders are removed
afterwards. A kill at any moment leaves ``latest.json`` naming a complete checkpoint (or none).
"""

from __future__ import annotations

import io
import os
import random
import shutil
from pathlib import Path
from typing import Any

import numpy as np
import torch
import yaml

from cofine.config import diff_keys, merge_dicts, read_yaml_mapping, to_dict
from cofine.errors import CofineError
from cofine.io import atomic_write_json, atomic_write_text, read_json_object, versions, write_error
from cofine.locks import LOCK_NAME, lock_run_dir
from cofine.training.config import VOLATILE_KEYS, TrainConfig

CKPT_DIR = "checkpoint"
LATEST = "latest.json"
RUN_FILES = ("config.yaml", "versions.json", "meta.json", "log.jsonl", "curves.png", "calibration.json")


# ---------------------------------------------------------------- RNG state


def rng_state() -> tuple[dict[str, Any], torch.Tensor]:
    """(JSON-able python/numpy states, torch CPU RNG state)."""
    kind, keys, pos, has_gauss, cached = np.random.get_state()
    py = random.getstate()
    state = {
        "python": [py[0], list(py[1]), py[2]],
        "numpy": [kind, keys.tolist(), int(pos), int(has_gauss), float(cached)],
    }
    return state, torch.get_rng_state()


def set_rng_state(state: dict[str, Any], torch_state: torch.Tensor) -> None:
    py = state["python"]
    random.setstate((py[0], tuple(py[1]), py[2]))
    kind, keys, pos, has_gauss, cached = state["numpy"]
    np.random.set_state((kind, np.asarray(keys, dtype=np.uint32), pos, has_gauss, cached))
    torch.set_rng_state(torch_state)


def seed_everything(seed: int) -> None:
    random.seed(seed)
    np.random.seed(seed % 2**32)
    torch.manual_seed(seed)


# ---------------------------------------------------------------- checkpoints


def _save(obj: Any, path: Path) -> None:
    """torch.save through memory, then a plain write: a full disk is a CofineError naming the file, not
    torch's errno-less ``RuntimeError: ... file write failed`` (LoRA checkpoints are a few MB)."""
    buf = io.BytesIO()
    torch.save(obj, buf)
    try:
        with open(path, "wb") as f:
            f.write(buf.getbuffer())
            f.flush()
            os.fsync(f.fileno())
    except OSError as e:
        raise write_error(path, e) from e


def save_checkpoint(
    run_dir: Path, epoch: int, trainable: dict[str, torch.Tensor], optimizer: dict, state: dict[str, Any]
) -> None:
    """Write checkpoint ``epoch`` atomically and point ``latest.json`` at it."""
    root = run_dir / CKPT_DIR
    root.mkdir(parents=True, exist_ok=True)
    name = f"epoch-{epoch:04d}"
    tmp = root / f".{name}.tmp-{os.getpid()}"
    shutil.rmtree(tmp, ignore_errors=True)
    try:
        tmp.mkdir()
        py_state, torch_rng = rng_state()
        _save(trainable, tmp / "trainable.pt")
        _save(optimizer, tmp / "optimizer.pt")
        _save(torch_rng, tmp / "rng.pt")
        atomic_write_json(tmp / "state.json", {**state, "epoch": epoch, "rng": py_state})
        final = root / name
        shutil.rmtree(final, ignore_errors=True)
        os.replace(tmp, final)
    except BaseException:  # a full disk or a Ctrl-C: no half-written folder is left for --resume to find
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    atomic_write_json(root / LATEST, {"epoch": epoch, "dir": name})
    for old in root.iterdir():
        if old.is_dir() and old.name != name:
            shutil.rmtree(old, ignore_errors=True)


def load_checkpoint(run_dir: Path) -> dict[str, Any] | None:
    """The latest complete checkpoint ({"state", "trainable", "optimizer", "torch_rng"}) or None."""
    latest = run_dir / CKPT_DIR / LATEST
    if not latest.is_file():
        return None
    fix = "restart the run with --overwrite"
    latest_rec = read_json_object(latest, "checkpoint pointer", fix)
    name = latest_rec.get("dir")
    if not isinstance(name, str) or not name or "/" in name or name in (".", ".."):
        raise CofineError(f"checkpoint pointer {latest} names no checkpoint folder ({name!r}); {fix}")
    d = run_dir / CKPT_DIR / name
    state = read_json_object(d / "state.json", "checkpoint state", fix)
    try:
        return {
            "state": state,
            "trainable": torch.load(d / "trainable.pt", weights_only=True, map_location="cpu"),
            "optimizer": torch.load(d / "optimizer.pt", weights_only=True, map_location="cpu"),
            "torch_rng": torch.load(d / "rng.pt", weights_only=True, map_location="cpu"),
        }
    except (OSError, KeyError, ValueError, RuntimeError) as e:
        raise CofineError(
            f"checkpoint in {run_dir / CKPT_DIR} is unreadable ({e}); restart the run with --overwrite"
        ) from None


# ---------------------------------------------------------------- run directory


def is_complete(run_dir: Path) -> bool:
    """A finished run has its final adapter and calibration.json (written last)."""
    return (run_dir / "adapter" / "cofine_adapter.json").is_file() and (run_dir / "calibration.json").is_file()


def prepare_run_dir(run_dir: Path, cfg: dict, meta: dict, resume: bool, overwrite: bool) -> str:
    """Check ``run_dir`` against the request; returns "fresh" or "resume". Never deletes on error.

    - non-empty without ``resume``/``overwrite`` → CofineError;
    - ``resume`` with a different saved config or data/model (``meta``) → CofineError naming the keys;
    - ``overwrite`` only removes a directory that holds a cofine run (config.yaml);
    - another live process writing ``run_dir`` → CofineError naming it (:mod:`cofine.locks`); the lock is
      taken first and held by this process until it exits, so two runs never mix their files;
    - a folder that cannot be created or written (read-only mount) → CofineError.
    """
    if run_dir.exists() and not run_dir.is_dir():
        raise CofineError(f"--out {run_dir} is a file, not a directory; choose a directory path")
    lock_run_dir(run_dir)  # creates run_dir: an unwritable --out fails here, before anything is written
    has_files = any(p.name != LOCK_NAME for p in run_dir.iterdir())
    saved_cfg = run_dir / "config.yaml"
    if has_files and resume:
        if not saved_cfg.is_file():
            raise CofineError(f"{run_dir} holds files but no cofine run (no config.yaml); choose another --out")
        saved = read_yaml_mapping(saved_cfg, "the run folder's own config.yaml")
        # a key added to TrainConfig after the run was saved held its default in that run
        saved = merge_dicts(to_dict(TrainConfig()), saved)
        diff = diff_keys(saved, cfg, ignore=VOLATILE_KEYS, missing_is_none=True)
        if diff:
            raise CofineError(
                f"--resume: {run_dir} holds a run with a different config (differs in: {', '.join(diff)}); "
                "resume with the same config and overrides, or choose a new --out"
            )
        meta_path = run_dir / "meta.json"
        if meta_path.is_file():
            old = read_json_object(meta_path, "run metadata", "restart the run with --overwrite")
            changed = [k for k in meta if k in old and old[k] != meta[k]]
            if changed:
                raise CofineError(
                    f"--resume: {run_dir} was trained on different inputs ({', '.join(changed)} changed); "
                    "resume with the original files, or choose a new --out"
                )
        return "resume"
    if has_files and not overwrite:
        raise CofineError(
            f"{run_dir} already holds files; pass --resume to continue that run, --overwrite to replace it, "
            "or choose a new --out"
        )
    if has_files:  # overwrite
        if not saved_cfg.is_file():
            raise CofineError(f"--overwrite: {run_dir} does not hold a cofine run (no config.yaml); refusing to delete it")
        for name in (*RUN_FILES, CKPT_DIR, "adapter"):
            p = run_dir / name
            shutil.rmtree(p) if p.is_dir() else p.unlink(missing_ok=True)
    return "fresh"


def small_cal_warning(n_cal: int, alpha: float, source: str) -> str | None:
    """The warning for a calibration set too small for 1-alpha (k = ceil((D+1)(1-alpha)) > D), else None.

    With k > D, Algorithm 1 gives delta = 0 at every epoch: every prediction set is full and the CoFine
    penalty is always on, so the run would train with a meaningless threshold.
    """
    from cofine.conformal.calibration import conformal_rank, min_calibration_size

    k = conformal_rank(max(n_cal, 1), alpha)
    if n_cal >= 1 and k <= n_cal:
        return None
    return (
        f"data.cal {source} holds D={n_cal} scenarios, too few for 1-alpha={1 - alpha:g} (k={k} > D): "
        f"delta = 0 at every epoch, every prediction set is full and the CoFine penalty never switches off; "
        f"use at least {min_calibration_size(alpha)} calibration scenarios or a larger conformal.alpha"
    )


def warn_small_cal(n_cal: int, alpha: float, source: str) -> None:
    """Print :func:`small_cal_warning` (if any) as ``cofine: warning: ...`` on stderr."""
    msg = small_cal_warning(n_cal, alpha, source)
    if msg:
        import sys

        print(f"cofine: warning: {msg}", file=sys.stderr)


def write_run_files(run_dir: Path, cfg: dict, meta: dict) -> None:
    header = "# resolved cofine train config (cofine.training.TrainConfig)\n"
    atomic_write_text(run_dir / "config.yaml", header + yaml.safe_dump(cfg, sort_keys=False))
    atomic_write_json(run_dir / "versions.json", versions())
    atomic_write_json(run_dir / "meta.json", meta)
