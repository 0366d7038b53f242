"""The experiments of paper §4 (Tables 1–4) as one resumable sweep: ``cofine experiment CONFIG|PRESET``.

Orchestrates the lower layers (envs -> scoring -> conformal -> training); it never re-implements them.
"""

from cofine.experiments.config import (
    ExperimentConfig,
    load_experiment_config,
    presets,
    resolve_config_path,
)
from cofine.experiments.pipeline import run_experiment
from cofine.experiments.plan import SubRun, plan_subruns, trained_models
from cofine.experiments.tables import render_table

__all__ = [
    "ExperimentConfig",
    "SubRun",
    "load_experiment_config",
    "plan_subruns",
    "presets",
    "render_table",
    "resolve_config_path",
    "run_experiment",
    "trained_models",
]
