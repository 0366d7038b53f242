"""Conformal calibration (Algorithm 1, eq. 2), prediction sets (eq. 1) and the §4.1 metrics.

Pure numpy: this package never imports torch or transformers.
"""

from cofine.conformal.calibration import (
    Calibration,
    calibrate,
    calibrate_scores,
    check_alpha,
    conformal_quantile,
    conformal_rank,
    full_sets_message,
    nonconformity,
    prediction_sets,
    true_action_scores,
)
from cofine.conformal.calibration_file import (
    calibration_record,
    identity_mismatch,
    read_calibration,
    write_calibration,
)
from cofine.conformal.metrics import METRIC_KEYS, evaluate_sets, per_action_top1, sweep_alphas
from cofine.conformal.predictor import ConformalPredictor, EpisodeScorer

__all__ = [
    "Calibration",
    "ConformalPredictor",
    "EpisodeScorer",
    "METRIC_KEYS",
    "calibrate",
    "calibrate_scores",
    "calibration_record",
    "check_alpha",
    "conformal_quantile",
    "conformal_rank",
    "evaluate_sets",
    "full_sets_message",
    "identity_mismatch",
    "nonconformity",
    "per_action_top1",
    "prediction_sets",
    "read_calibration",
    "sweep_alphas",
    "true_action_scores",
    "write_calibration",
]
