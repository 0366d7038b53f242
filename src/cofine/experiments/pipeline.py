"""``run_experiment``: the whole of paper §4 in one call — plan, run (resumable), analyse, report.

Output folder::

    config.yaml  experiment.json  versions.json   resolved config, resolved model, provenance
    data/{train,cal,val,ood}.jsonl                the same scenarios for every method
    runs/<method>-l<λ>-s<seed>/                   fine-tuning runs (cofine.training layout)
    scores/<model>/{cal,val,ood}.jsonl            g(·|ℓ) of every model
    done/<kind>-<name>.json                       done-markers of finished sub-runs
    results.json  REPORT.md  *.png                every number, the four tables, the figures
"""

from __future__ import annotations

import datetime
import json
import shlex
import sys
import time
from pathlib import Path
from typing import Any

import yaml

from cofine.config import as_overrides, diff_keys, get_dotted, to_dict
from cofine.errors import CofineError
from cofine.experiments import analysis
from cofine.experiments.config import (
    ExperimentConfig,
    defining_dict,
    strip_non_defining,
)
from cofine.experiments.executors import check_runtime
from cofine.experiments.report import write_report
from cofine.experiments.sweep import (
    PRETRAINED,
    Stages,
    opening_lines,
    plan_subruns,
    run_sweep,
    trained_models,
)
from cofine.experiments.tables import domain_of
from cofine.io import atomic_write_json, atomic_write_text, disk_full_means, read_json_object, versions
from cofine.locks import LOCK_NAME, lock_run_dir

STATE = "experiment.json"
UNSET = "<unset>"


def _short(v: Any) -> str:
    s = json.dumps(v)
    return s if len(s) <= 40 else s[:37] + "..."


def _resume_hint(old: dict, diff: list[str], out: Path) -> str:
    """How to resume the saved run (a preset's default may have changed since it was made): the overrides
    that give back its values where all of them are plain scalars the run set, else the folder's own
    resolved config (``config.yaml``, written by :func:`prepare_out`)."""
    values = [get_dotted(old, k, UNSET) for k in diff]
    if any(v is UNSET or isinstance(v, (dict, list)) for v in values):
        return (f"resume that run with its own config: "
                f"`cofine experiment {shlex.quote(str(out / 'config.yaml'))} --out {shlex.quote(str(out))}`")
    sets = " ".join(shlex.quote(o) for o in as_overrides(dict(zip(diff, values, strict=True))))
    return f"add `{sets}` to resume that run"


def check_out(cfg: ExperimentConfig, out: Path, model: str | None) -> None:
    """The run folder is new, empty, or holds a run of this config with this model (else an error naming
    the difference and the fix); reads only, so ``--plan`` says it too."""
    if out.exists() and not out.is_dir():
        raise CofineError(f"--out {out} is a file, not a folder; pass a folder path for the run")
    state_path = out / STATE
    if state_path.is_file():
        saved = read_json_object(state_path, "experiment state (which config the folder holds)",
                                 fix="restore it, or pass a new --out")
        if saved.get("kind") != "cofine-experiment" or not isinstance(saved.get("config"), dict):
            raise CofineError(f"experiment state {state_path} holds no config mapping (kind cofine-experiment, "
                              "config {...}); restore it, or pass a new --out")
        old, new = strip_non_defining(saved["config"]), defining_dict(cfg)
        diff = diff_keys(old, new)
        if diff:
            what = "; ".join(f"{k}: {_short(get_dotted(old, k, UNSET))} -> {_short(get_dotted(new, k, UNSET))}"
                             for k in diff[:6])
            raise CofineError(
                f"output folder {out} holds a run of a different config ({what}); pass a new --out for this "
                f"config (or delete {out} if its sub-runs are not needed), or {_resume_hint(old, diff, out)}"
            )
        if saved.get("resolved_model") != model:
            raise CofineError(
                f"output folder {out} was run with model {saved.get('resolved_model')!r}, now {model!r} would be "
                "used; pass a new --out, or make the same model available again"
            )
    elif out.is_dir() and any(p.name != LOCK_NAME for p in out.iterdir()):
        raise CofineError(
            f"output folder {out} is not empty and holds no cofine experiment; pass a new --out"
        )


def prepare_out(cfg: ExperimentConfig, out: Path, model: str | None) -> None:
    """Claim the run folder (its lock, held until this process exits) and write the resolved config and
    versions; :func:`check_out` first, and again under the lock (another writer may have claimed it)."""
    check_out(cfg, out, model)  # before the lock makes the folder
    lock_run_dir(out, "experiment folder")
    check_out(cfg, out, model)
    atomic_write_text(out / "config.yaml", yaml.safe_dump(to_dict(cfg), sort_keys=False))
    atomic_write_json(out / "versions.json", versions())
    if not (out / STATE).is_file():
        atomic_write_json(out / STATE, {"kind": "cofine-experiment", "config": defining_dict(cfg),
                                        "resolved_model": model})


def make_figures(cfg: ExperimentConfig, out: Path, results: analysis.Analysis, logs: dict) -> dict[str, Path]:
    from cofine.experiments import plots  # matplotlib only where figures are drawn

    level = analysis.level_key(cfg.eval.coverage)
    group_results, groups_of = results.groups, {m.name: m.group for m in trained_models(cfg)}
    dom = domain_of(cfg.data.distribution)
    figs: dict[str, Path | None] = {
        "alpha_curves.png": plots.plot_alpha_curves(group_results, out / "alpha_curves.png", cfg.eval.coverage),
        "training_curves.png": plots.plot_training_curves(logs, groups_of, out / "training_curves.png"),
        "help_rate_per_family.png": plots.plot_family_help(group_results, level, "val",
                                                           out / "help_rate_per_family.png", dom),
        "set_size_hist.png": plots.plot_set_size_hist(group_results, "val", level, out / "set_size_hist.png", dom),
    }
    if cfg.data.n_ood > 0:
        figs["help_rate_per_family_ood.png"] = plots.plot_family_help(
            group_results, level, "ood", out / "help_rate_per_family_ood.png", dom
        )
    return {k: v for k, v in figs.items() if v is not None}


def run_experiment(cfg: ExperimentConfig, out: str | Path, stages: Stages | None = None,
                   command: str | None = None, estimate: bool = False) -> dict:
    """Run (or resume) the sweep of §4 into ``out`` and write results.json, REPORT.md and the figures.

    ``stages`` executes the sub-runs (default: the real layers, ``RealStages``). With ``estimate`` the run
    first prints ``--plan``'s estimate for this machine on stderr (``sweep.opening_lines``), once the folder
    is claimed. Returns the results dict.
    """
    from cofine.scoring.models import (
        resolve_model,  # torch: not when only tables are imported (cofine evaluate)
    )

    out = Path(out)
    t0 = time.monotonic()
    model, note = resolve_model(cfg.model, cfg.fallback_model)
    if note:
        print(f"cofine experiment: {note}", file=sys.stderr)
    if stages is None:
        from cofine.experiments.stages import RealStages

        stages = RealStages(cfg)
    with disk_full_means(f"disk full while writing to {out}: free space on that disk and run the same command "
                         "again (finished sub-runs are kept and reused)"):  # also a temp file atomic_open wrapped
        subruns = plan_subruns(cfg, model)
        stages.check(subruns, out)  # bad train.* keys fail before the folder is claimed
        check_runtime(cfg.runtime)  # so do more GPU workers than GPUs, a Ray backend without ray
        prepare_out(cfg, out, model)
        if estimate:
            print("\n".join(opening_lines(subruns, cfg, stages, out)), file=sys.stderr, flush=True)
        markers = run_sweep(subruns, out, stages, runtime=cfg.runtime)
        res = analysis.analyse(cfg, out, [PRETRAINED] * cfg.methods.pretrained + trained_models(cfg))
        logs = {m.name: analysis.read_log(out / "runs" / m.name / "log.jsonl") for m in trained_models(cfg)}
        figures = make_figures(cfg, out, res, logs)
        info = _run_info(cfg, out, command, model, note, res.models, markers, stages, time.monotonic() - t0)
        info["invocations"] = record_invocation(out, info, cfg.runtime.parallel)
        numbers = res.to_json()
        results = {
            "kind": "cofine-experiment-results",
            "schema": 1,
            "config": to_dict(cfg),
            "run": info,
            "tables": numbers["tables"],
            "groups": numbers["groups"],
            "models": numbers["models"],
            "training_logs": logs,
            "figures": sorted(figures),
        }
        atomic_write_json(out / "results.json", results)
        write_report(out / "REPORT.md", results, figures, res)
    return results


INVOCATIONS = "invocations.json"


def record_invocation(out: Path, info: dict, parallel: int) -> list[dict]:
    """Append this invocation (date, wall clock, sub-runs run / reused) to ``out/invocations.json`` and
    return the whole history, so a later re-analysis (everything reused) keeps the run's real wall clock.

    A folder written before this history existed starts it from its last results.json.
    """
    path, results = out / INVOCATIONS, out / "results.json"
    history: list[dict] = []
    fix = "starting a new wall-clock history (it only records the earlier invocations' times)"
    try:  # a finished sweep never fails over its history, but says so
        if path.is_file():
            history = list(read_json_object(path, "wall-clock history", fix)["invocations"])
        elif results.is_file():
            old = read_json_object(results, "results of the last invocation", fix)
            history = [_invocation(old["run"], old.get("config", {}).get("runtime", {}).get("parallel"))]
    except CofineError as e:
        print(f"cofine experiment: {e}", file=sys.stderr)
        history = []
    except (KeyError, TypeError):
        print(f"cofine experiment: {path if path.is_file() else results} lacks the invocation fields; {fix}",
              file=sys.stderr)
        history = []
    history.append(_invocation(info, parallel))
    atomic_write_json(path, {"invocations": history})
    return history


def _invocation(info: dict, parallel: int | None) -> dict:
    n_ran = info["n_subruns"] - info["n_reused"]
    return {"date": info["date"], "elapsed_s": info["elapsed_s"], "n_ran": n_ran,
            "n_reused": info["n_reused"], "parallel": parallel}


def _run_info(cfg, out, command, model, note, models, markers, stages: Stages, elapsed: float) -> dict:
    identity = next((m.get("model") for m in models.values() if m.get("model")), model)
    return {
        "command": command or f"cofine experiment <config> --out {out}",
        "date": datetime.datetime.now().astimezone().isoformat(timespec="seconds"),
        "machine": stages.machine(),
        "model_identity": identity,
        "resolved_model": model,
        "model_note": note,
        "elapsed_s": elapsed,
        "n_subruns": len(markers),
        "n_reused": sum(not m["ran"] for m in markers.values()),
        "subruns": {
            k: {"elapsed_s": m.get("elapsed_s", 0.0), "ran": m["ran"], "summary": m.get("summary"),
                "node": m.get("node")}
            for k, m in markers.items()
        },
    }
