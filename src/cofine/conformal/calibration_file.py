"""The CALIB.json written by ``cofine calibrate`` (docs/contracts.md, kind "cofine-calibration")."""

from __future__ import annotations

from pathlib import Path

from cofine.conformal.calibration import Calibration, check_alpha, full_sets_message
from cofine.errors import CofineError
from cofine.io import atomic_write_json, read_json_object, sha256_file, versions

KIND = "cofine-calibration"
IDENTITY_KEYS = ("model", "adapter", "prompt_style")


def calibration_record(
    cal: Calibration,
    scores_header: dict,
    scores_path: str | Path | None,
    *,
    cal_metrics: dict | None = None,
) -> dict:
    """The JSON object for ``cal``: δ, α, D (= n), k, q̂, full-sets flag, model identity, provenance.

    ``scores_header`` gives model, adapter, prompt_style, dataset and dataset_sha256 (a scores file's
    header, or the same fields of a training run). ``scores_path`` is the calibration scores file, or
    None when δ was computed without one (a training run: "scores" and "scores_sha256" are null).
    ``cal_metrics`` (the training run's metrics on M_cal) is written as "cal_metrics" when given.
    """
    record = {
        "kind": KIND,
        "schema": 1,
        **cal.to_dict(),
        "coverage_target": 1.0 - cal.alpha,
        "empty_warning": full_sets_message(cal),
        "model": scores_header.get("model"),
        "adapter": scores_header.get("adapter"),
        "prompt_style": scores_header.get("prompt_style"),
        "dataset": scores_header.get("dataset"),
        "dataset_sha256": scores_header.get("dataset_sha256"),
        "scores": None if scores_path is None else str(scores_path),
        "scores_sha256": None if scores_path is None else sha256_file(scores_path),
    }
    if cal_metrics is not None:
        record["cal_metrics"] = cal_metrics
    record["versions"] = versions()
    return record


def write_calibration(path: str | Path, record: dict, overwrite: bool = False) -> None:
    atomic_write_json(path, record, overwrite=overwrite)


QHAT_TOLERANCE = 1e-6  # q̂ and 1 − δ differ only by float rounding


def _is_num(x: object) -> bool:
    return isinstance(x, int | float) and not isinstance(x, bool)


def _is_int(x: object) -> bool:
    return isinstance(x, int) and not isinstance(x, bool)


def check_calibration_record(rec: dict, where: str, fix: str) -> None:
    """Every field of a calibration record with its type and range; CofineError names the key."""
    checks = (
        ("alpha", _is_num, "a number in (0, 1)"),
        ("delta", _is_num, "a number in [0, 1]"),
        ("qhat", _is_num, "a number"),
        ("k", _is_int, "an integer"),
        ("n", _is_int, "an integer (the number D of calibration scenarios)"),
    )
    for key, ok, says in checks:
        if key not in rec:
            raise CofineError(f"{where} lacks '{key}'; {fix}")
        if not ok(rec[key]):
            raise CofineError(f"{where}: '{key}' must be {says}, got {rec[key]!r}; {fix}")
    if "full_sets" in rec and not isinstance(rec["full_sets"], bool):
        raise CofineError(f"{where}: 'full_sets' must be true or false, got {rec['full_sets']!r}; {fix}")
    for key in IDENTITY_KEYS:
        if rec.get(key) is not None and not isinstance(rec[key], str):
            raise CofineError(f"{where}: '{key}' must be a string or null, got {rec[key]!r}; {fix}")
    if not 0.0 < rec["alpha"] < 1.0:
        raise CofineError(f"{where}: alpha {rec['alpha']} is outside (0, 1); {fix}")
    if not 0.0 <= rec["delta"] <= 1.0:
        raise CofineError(f"{where}: delta {rec['delta']} is outside [0, 1]; {fix}")
    if rec["n"] < 1 or rec["k"] < 1:
        raise CofineError(f"{where}: k {rec['k']} and n {rec['n']} must be at least 1; {fix}")
    # Algorithm 1 makes q̂ the k-th smallest nonconformity 1 − s and δ that same s, so q̂ = 1 − δ
    # (and q̂ = 1, δ = 0 for full sets); a file where they disagree was edited or mixed from two runs.
    if abs(rec["qhat"] - (1.0 - rec["delta"])) > QHAT_TOLERANCE:
        raise CofineError(
            f"{where}: qhat {rec['qhat']} is not 1 - delta = {1.0 - rec['delta']:.6g} (Algorithm 1 makes them "
            f"agree); the file was edited or mixed from two runs, {fix}"
        )


def read_calibration(path: str | Path) -> tuple[Calibration, dict]:
    """The one reader of CALIB.json / a run's calibration.json; returns (Calibration, full record).

    Checks: UTF-8 JSON object, kind, and every field's type and range (:func:`check_calibration_record`).
    """
    path = Path(path)
    fix = f"create it with `cofine calibrate CAL_SCORES --alpha 0.05 --out {path}`"
    if not path.is_file():
        raise CofineError(f"calibration file {path} does not exist; {fix}")
    rec = read_json_object(path, "calibration file", fix)
    if rec.get("kind") != KIND:
        raise CofineError(f"{path} is not a cofine calibration file (kind must be '{KIND}'); {fix}")
    check_calibration_record(rec, f"calibration file {path}", fix)
    cal = Calibration.from_dict(rec)
    check_alpha(cal.alpha)
    return cal, rec


def identity_mismatch(a: dict, b: dict, b_name: str = "") -> list[str]:
    """Identity fields (model, adapter, prompt style) that differ between two headers/records, in words.

    A key missing from either side is not compared, nor is prompt_style when either side is None (a
    file that does not record it). ``b_name`` labels ``b``'s values: "model 'x' vs loaded 'y'".
    """
    label = f"{b_name} " if b_name else ""
    out = []
    for key in IDENTITY_KEYS:
        if key not in a or key not in b:
            continue
        if key == "prompt_style" and (a[key] is None or b[key] is None):
            continue
        if a[key] != b[key]:
            out.append(f"{key} {a[key]!r} vs {label}{b[key]!r}")
    return out
