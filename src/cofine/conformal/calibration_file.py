"""The CALIB.json written by ``cofine calibrate`` (docs/contracts.md, kind "cofine-calibration")."""

from __future__ import annotations

import json
from pathlib import Path

from cofine.conformal.calibration import Calibration, check_alpha
from cofine.errors import CofineError
from cofine.io import atomic_write_json, sha256_file, versions

KIND = "cofine-calibration"
IDENTITY_KEYS = ("model", "adapter", "prompt_style")


def calibration_record(cal: Calibration, scores_header: dict, scores_path: str | Path) -> dict:
    """The JSON object for ``cal``: δ, α, D (= n), k, q̂, full-sets flag, model identity, provenance."""
    warning = None
    if cal.full_sets:
        warning = (
            f"k={cal.k} > D={cal.n}: too few calibration scenarios for 1-alpha={1 - cal.alpha:g}; "
            "delta = 0 and every prediction set is the full action set"
        )
    return {
        "kind": KIND,
        "schema": 1,
        **cal.to_dict(),
        "coverage_target": 1.0 - cal.alpha,
        "empty_warning": warning,
        "model": scores_header.get("model"),
        "adapter": scores_header.get("adapter"),
        "prompt_style": scores_header.get("prompt_style"),
        "dataset": scores_header.get("dataset"),
        "dataset_sha256": scores_header.get("dataset_sha256"),
        "scores": str(scores_path),
        "scores_sha256": sha256_file(scores_path),
        "versions": versions(),
    }


def write_calibration(path: str | Path, record: dict, overwrite: bool = False) -> None:
    atomic_write_json(path, record, overwrite=overwrite)


def read_calibration(path: str | Path) -> tuple[Calibration, dict]:
    """Load and validate a CALIB.json; returns (Calibration, full record)."""
    path = Path(path)
    fix = f"create it with `cofine calibrate CAL_SCORES --alpha 0.05 --out {path}`"
    if not path.is_file():
        raise CofineError(f"calibration file {path} does not exist; {fix}")
    try:
        rec = json.loads(path.read_text(encoding="utf-8"))
    except (json.JSONDecodeError, UnicodeDecodeError):
        raise CofineError(f"calibration file {path} is not valid JSON; {fix}") from None
    if not isinstance(rec, dict) or rec.get("kind") != KIND:
        raise CofineError(f"{path} is not a cofine calibration file (kind must be '{KIND}'); {fix}")
    cal = Calibration.from_dict(rec)
    check_alpha(cal.alpha)
    if not (0.0 <= cal.delta <= 1.0):
        raise CofineError(f"{path}: delta {cal.delta} is outside [0, 1]; {fix}")
    return cal, rec


def identity_mismatch(a: dict, b: dict) -> list[str]:
    """Names of identity fields (model, adapter, prompt style) that differ between two headers/records."""
    out = []
    for key in IDENTITY_KEYS:
        if key not in a or key not in b:
            continue
        if key == "prompt_style" and (a[key] is None or b[key] is None):
            continue
        if a[key] != b[key]:
            out.append(f"{key} {a[key]!r} vs {b[key]!r}")
    return out
