"""The experiments of paper §4 (Tables 1–4) as one resumable sweep: ``cofine experiment CONFIG|PRESET``.

Reads top to bottom: ``config`` (the experiment YAML) -> ``sweep`` (the plan of sub-runs and the scheduler)
-> ``stages`` (each sub-run through the lower layers) -> ``analysis`` (every number, typed) -> ``tables`` /
``plots`` / ``verdict`` / ``report``; ``pipeline.run_experiment`` ties them together. It orchestrates the
lower layers (envs -> scoring -> conformal -> training) and never re-implements them.
"""

from cofine.experiments.config import (
    ExperimentConfig,
    load_experiment_config,
    presets,
    resolve_config_path,
)
from cofine.experiments.pipeline import run_experiment
from cofine.experiments.sweep import Group, Model, Stages, SubRun, plan_subruns, trained_models
from cofine.experiments.tables import render_table

__all__ = [
    "ExperimentConfig",
    "Group",
    "Model",
    "Stages",
    "SubRun",
    "load_experiment_config",
    "plan_subruns",
    "presets",
    "render_table",
    "resolve_config_path",
    "run_experiment",
    "trained_models",
]
