"""README.md's results block is in the form scripts/readme_results.py writes today.

The block's numbers come from a run whose folder is not in git (runs/ is ignored), so the test cannot
re-render them; it renders a results.json of the same shape (the methods and seeds of the preset the
block names, Table 1's paired bootstrap) and checks that the README's block differs from it only in the
numbers, the command and the machine, and that the parts that do not depend on the run are the script's,
byte for byte.
"""

from __future__ import annotations

import importlib.util
import re
from pathlib import Path

from cofine.config import to_dict
from cofine.experiments.analysis import Analysis, aggregate, build_tables
from cofine.experiments.sweep import Group

ROOT = Path(__file__).parents[2]


def _script():
    spec = importlib.util.spec_from_file_location("readme_results", ROOT / "scripts/readme_results.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _model(help_rate: float, set_size: float) -> dict:
    m = {"set_size": set_size, "help_rate": help_rate, "coverage": 0.94, "verification_rate": 0.0,
         "top1_step_accuracy": 0.8, "autonomous_success_rate": 0.0, "empty_step_rate": 0.0, "n_scenarios": 100}
    lvl = {"delta": 0.02, "val": {**m, "per_family": {"GoTo": dict(m)}}}
    curve = {"coverage_target": [0.9], "val": {k: [0.1] for k in ("help_rate", "set_size", "coverage", "verification_rate")}}
    return {"levels": {k: lvl for k in ("0.85", "0.9", "0.95", "0.96")}, "curve": curve,
            "set_size_hist": {"val": [0, 1, 1, 1, 1, 1, 1]}}


def results_like(preset: str = "cpu") -> dict:
    """A results.json shaped like a run of ``preset``: one pre-trained model, UA, UI where the preset
    trains it, and CoFine at its main λ, over its seeds."""
    from cofine.experiments import load_experiment_config

    cfg_obj = load_experiment_config(preset)
    seeds, lam = cfg_obj.methods.seeds, cfg_obj.methods.main_lambda
    models = {"pretrained": _model(1.0, 5.7)}
    groups = {Group("pretrained"): ["pretrained"]}
    trained = [(Group("ua"), "ua-l0", (0.92, 0.94, 0.96), (2.6, 2.8, 3.1)),
               (Group("ui"), "ui", (1.0, 0.99, 1.0), (5.8, 5.9, 6.0)),
               (Group("cofine", lam), f"cofine-l{lam:g}", (0.9, 0.92, 0.94), (2.5, 2.8, 3.0))]
    for group, name, helps, sizes in trained:
        if group.method == "ui" and not cfg_obj.methods.ui:
            continue
        groups[group] = [f"{name}-s{s}" for s in seeds]
        models.update({f"{name}-s{s}": _model(h, z) for s, h, z in zip(seeds, helps, sizes, strict=False)})
    analysis = Analysis(models, agg := aggregate(models, groups, "std"), build_tables(agg, 0.95, [0.85, 0.9, 0.96], lam))
    ci = {m: {"metric": m, "diff": d, "lo": lo, "hi": hi, "level": 0.95, "n_boot": 1000}
          for m, d, lo, hi in (("set_size", -0.037, -0.11, 0.123), ("help_rate", -0.02, -0.037, 0.009),
                               ("verification_rate", 0.0, 0.0, 0.0), ("coverage", -0.007, -0.027, 0.02))}
    analysis.tables["table1"].differences = {"a": "ua", "b": f"cofine-l{lam:g}", "seeds": len(seeds), "ci": ci}
    cfg = to_dict(cfg_obj)
    run = {"command": f"cofine experiment {preset}", "date": "2026-01-01T00:00:00+00:00", "machine": "test box",
           "model_identity": "tiny:0", "elapsed_s": 60.0, "n_subruns": 1, "n_reused": 0,
           "subruns": {"data/val": {"elapsed_s": 1.0, "ran": True}}}
    return {"config": cfg, "run": run, **analysis.to_json()}


def _readme_run() -> str:
    """The run folder the README's block says it was written from (``runs/experiments/<preset>``)."""
    found = re.search(r"readme_results\.py (runs/experiments/([\w-]+))`", (ROOT / "README.md").read_text())
    assert found, "the README's results block does not name the run folder it was written from"
    return found.group(1)


def _readme_block() -> list[str]:
    text = (ROOT / "README.md").read_text()
    mod = _script()
    start, end = text.index(mod.README_BEGIN), text.index(mod.README_END) + len(mod.README_END)
    return text[start:end].splitlines()


def _skeleton(line: str) -> str:
    """A line without what depends on the run: the command, the machine, every number and sign, bold marks."""
    line = re.sub(r"^- `[^`]*`", "- `COMMAND`", line)
    line = re.sub(r"machine: .*", "machine: MACHINE", line)
    return re.sub(r"[-+]?\d+(\.\d+)?", "N", line).replace("**", "")


def test_the_readme_block_is_in_the_form_the_script_writes():
    block, run = _readme_block(), _readme_run()
    rendered = _script().render_readme_results(results_like(Path(run).name), run).splitlines()
    assert [_skeleton(x) for x in block] == [_skeleton(x) for x in rendered]
    paper = [x for x in rendered if x.startswith("| Paper: ") or x.startswith("_Paper rows")]
    assert len(paper) == 3 and all(x in block for x in paper)  # the paper's rows and note, byte for byte
    assert block[1] == rendered[1]  # the "written by" comment names the same command and run folder


def test_the_block_holds_table1_only():
    rendered = _script().render_readme_results(results_like("cpu"), "runs/experiments/cpu")
    assert rendered.count("**Table 1.**") == 1 and "**Table 2.**" not in rendered
    assert "Where the effect agrees" not in rendered and "min summed" not in rendered
    assert "| UI | " in rendered and "| Paper: Ours (λ=0.1) | **1.109** (-2.54%)" in rendered
    assert "paired 95% bootstrap interval over 3 seed pair(s)" in rendered


def test_the_script_rewrites_the_readme_block_in_place(tmp_path, monkeypatch):
    import json

    mod, block, named = _script(), _readme_block(), _readme_run()
    monkeypatch.chdir(tmp_path)  # the one command the README names, run from a checkout's root
    run = Path(named)
    run.mkdir(parents=True)
    (run / "results.json").write_text(json.dumps(results_like(run.name)))
    readme = Path("README.md")
    readme.write_text("top\n" + "\n".join(block) + "\nafter\n")
    assert mod.main([named]) == 0
    new = readme.read_text()
    assert new.startswith("top\n") and new.endswith("\nafter\n") and "test box" in new
    assert [_skeleton(x) for x in new.splitlines()[1:-1]] == [_skeleton(x) for x in block]
