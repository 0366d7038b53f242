"""REPORT.md from a hand-made results dict: the four tables, figures that exist, appendices, provenance."""

from __future__ import annotations

from pathlib import Path

from cofine.config import to_dict
from cofine.experiments import ExperimentConfig
from cofine.experiments.analysis import Analysis, aggregate, build_tables
from cofine.experiments.report import render_report, write_report
from cofine.experiments.sweep import Group

GROUPS = {Group("ua"): ["ua-l0-s0"], Group("ui"): ["ui-s0"], Group("cofine", 0.1): ["cofine-l0.1-s0"]}


def _numbers(models: dict) -> dict:
    """The models, groups and tables entries of a results.json, from hand-made per-model metrics."""
    agg = aggregate(models, {g: n for g, n in GROUPS.items() if n[0] in models}, "std")
    return Analysis(models, agg, build_tables(agg, 0.95, [0.85, 0.9, 0.96], 0.1)).to_json()


def _model(help_rate, ood=True):
    m = {
        "set_size": 1 + help_rate,
        "help_rate": help_rate,
        "coverage": 0.97,
        "verification_rate": 1 - 2 * help_rate,
    }
    m.update(top1_step_accuracy=0.9, autonomous_success_rate=0.5, empty_step_rate=0.01, n_scenarios=8)
    fam = {"GoTo": dict(m), "PutNext": {**m, "help_rate": help_rate / 2}}
    lvl = {"delta": 0.3, "val": {**m, "per_family": fam}}
    if ood:
        lvl["ood"] = {**m, "per_family": fam}
    curve = {
        "coverage_target": [0.9],
        "val": {k: [0.1] for k in ("help_rate", "set_size", "coverage", "verification_rate")},
    }
    levels = {k: lvl for k in ("0.85", "0.9", "0.95", "0.96")}
    return {"levels": levels, "curve": curve, "set_size_hist": {"val": [0, 7, 1, 0, 0, 0, 0]}}


def _results(ood=True):
    cfg = ExperimentConfig(name="t")
    models = {"ua-l0-s0": _model(0.2, ood), "ui-s0": _model(0.9, ood), "cofine-l0.1-s0": _model(0.1, ood)}
    run = {
        "command": "cofine experiment t",
        "date": "2026-01-01T00:00:00+00:00",
        "machine": "test box",
        "model_identity": "tiny:0",
        "model_note": None,
        "elapsed_s": 12.0,
        "n_subruns": 2,
        "n_reused": 1,
        "subruns": {
            "data/val": {"elapsed_s": 1.5, "ran": True},
            "score/ua-l0-s0": {"elapsed_s": 3.0, "ran": False},
        },
    }
    return {"config": to_dict(cfg), "run": run, **_numbers(models)}


def _readme_script():
    """scripts/readme_results.py as a module (it writes the README's results block)."""
    import importlib.util

    spec = importlib.util.spec_from_file_location("readme_results", Path(__file__).parents[2] / "scripts/readme_results.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_report_has_tables_figures_and_appendices(tmp_path):
    figs = {"alpha_curves.png": tmp_path / "alpha_curves.png"}
    text = render_report(_results(), figs)
    for part in (
        "**Table 1.**",
        "**Table 2.**",
        "**Table 3.**",
        "**Table 4.**",
        "## Appendix A",
        "## Appendix B",
    ):
        assert part in text
    assert (
        text.index("**Table 1.**")
        < text.index("**Table 2.**")
        < text.index("**Table 3.**")
        < text.index("**Table 4.**")
    )
    assert "![" in text and "(alpha_curves.png)" in text and "training_curves.png" not in text
    assert "`cofine experiment t`" in text and "test box" in text and "`tiny:0`" in text
    assert "| UI | **1.900" not in text  # UI is worse than UA: not bold
    assert "| UI | 1.900 (+58.33%)" in text
    assert "| PutNext | CoFine λ=0.1 | 8 |" in text  # per-family appendix rows
    assert "| score/ua-l0-s0 | 3.0 | reused |" in text


def test_report_labels_a_family_subset_as_not_comparable_with_the_paper():
    assert "only**" not in render_report(_results(), {})
    results = _results()
    results["config"]["data"]["families"] = ["GoTo", "PickUp"]
    assert "**families GoTo, PickUp only**: a subset of the paper's D" in render_report(results, {})


def test_report_without_ood_has_no_table4(tmp_path):
    p = write_report(tmp_path / "REPORT.md", _results(ood=False), {})
    text = Path(p).read_text()
    assert "**Table 3.**" in text and "**Table 4.**" not in text and "OOD (D′" not in text


def test_readme_block_comes_from_results_and_replaces_only_the_block():
    from cofine.errors import CofineError

    mod = _readme_script()
    README_BEGIN, README_END = mod.README_BEGIN, mod.README_END
    render_readme_results, replace_readme_block = mod.render_readme_results, mod.replace_readme_block

    res = _results()
    block = render_readme_results(res, "runs/x")
    assert block.startswith(README_BEGIN) and block.endswith(README_END)
    assert "cofine experiment t" in block and "test box" in block and "2026-01-01" in block
    assert "min summed" not in block and "Where the effect agrees" not in block  # those are in REPORT.md
    # with a history: the date of the last invocation that ran sub-runs, not of a later re-analysis
    res["run"]["invocations"] = [
        {"date": "2026-01-01T00:00:00+00:00", "elapsed_s": 3000.0, "n_ran": 2},
        {"date": "2026-01-02T00:00:00+00:00", "elapsed_s": 600.0, "n_ran": 1},
        {"date": "2026-01-03T00:00:00+00:00", "elapsed_s": 9.0, "n_ran": 0},
    ]
    res["run"]["date"] = "2026-01-03T00:00:00+00:00"
    hist = render_readme_results(res, "runs/x")
    assert "`cofine experiment t`, 2026-01-02T00:00:00+00:00; tables rebuilt from its scores on 2026-01-03" in hist
    # Ours' help rate 0.1 and UA's 0.2 from the hand-made results, and the paper's UA row, are both there.
    assert "10.0%" in block and "20.0%" in block and "| Paper: UA | 1.138 | 12.7%" in block
    readme = f"# T\n\nintro\n\n{README_BEGIN}\nold numbers\n{README_END}\n\nafter\n"
    new = replace_readme_block(readme, block)
    assert "old numbers" not in new and new.startswith("# T\n\nintro\n\n") and new.endswith("\n\nafter\n")
    assert replace_readme_block(new, block) == new  # idempotent
    try:
        replace_readme_block("# no markers\n", block)
    except CofineError as e:
        assert "results:begin" in str(e)
    else:
        raise AssertionError("a README without markers must be refused")


def test_readme_results_script_writes_block_and_refuses_missing_run(tmp_path, capsys):
    import json

    mod = _readme_script()
    README_BEGIN, README_END = mod.README_BEGIN, mod.README_END

    run = tmp_path / "run"
    run.mkdir()
    (run / "results.json").write_text(json.dumps(_results()))
    readme = tmp_path / "README.md"
    readme.write_text(f"top\n{README_BEGIN}\n{README_END}\n")
    assert mod.main([str(run), str(readme)]) == 0
    assert "test box" in readme.read_text() and readme.read_text().startswith("top\n")
    before = readme.read_text()
    assert mod.main([str(tmp_path / "nope"), str(readme)]) == 2
    assert "results.json not found" in capsys.readouterr().err and readme.read_text() == before


def test_alpha_grid_past_the_calibration_size_is_flagged_full_in_curve_plot_and_report(tmp_path, monkeypatch):
    import numpy as np

    from cofine.experiments import analysis
    from cofine.experiments.plots import plot_alpha_curves

    rng = np.random.default_rng(0)

    def fake_arrays(path):  # D = 4 calibration scenarios, 3 validation ones, 2 steps each
        n = 4 if path.name == "cal.jsonl" else 3
        probs = [0.3 * rng.dirichlet(np.ones(6), size=2) for _ in range(n)]  # (2, 6) each
        for p in probs:  # the true actions (2, then 0) get >= 0.7: confident, small sets below k > D
            p[0, 2] += 0.7
            p[1, 0] += 0.7
        return {"model": "tiny:0"}, probs, [np.array([2, 0])] * n, ["GoTo"] * n

    monkeypatch.setattr(analysis, "_arrays", fake_arrays)
    (tmp_path / "val.jsonl").touch()
    # k = ceil(5 (1-α)): 3 and 4 <= D at 1-α = 0.5, 0.8; 5 > D at 0.9 -> q̂ = +∞, all six options in every set
    m = analysis.evaluate_model(tmp_path, [0.8], [0.5, 0.8, 0.9], 0.8)
    assert m["curve"]["full_sets"] == [False, False, True]
    assert m["curve"]["val"]["set_size"][2] == 6.0 and m["curve"]["val"]["set_size"][1] < 6.0
    agg = analysis.aggregate({"a": m, "b": m}, {Group("ua"): ["a", "b"]}, "std")
    assert agg[Group("ua")].curve["full_sets"] == [False, False, True]
    assert plot_alpha_curves(agg, tmp_path / "curves.png", 0.8).stat().st_size > 1000
    from cofine.experiments.report import _full_sets_note

    assert "From 1−α = 90 % on (hatched), k = ⌈(D+1)(1−α)⌉ exceeds" in _full_sets_note(agg)
    assert _full_sets_note(analysis.aggregate({"a": m}, {Group("ua"): ["a"]}, "std")) != ""
    m["curve"]["full_sets"] = [False] * 3
    assert _full_sets_note(analysis.aggregate({"a": m}, {Group("ua"): ["a"]}, "std")) == ""


def test_table_rows_at_a_level_with_k_above_d_are_marked_and_explained():
    from cofine.experiments.tables import render_table

    models = {"ua-l0-s0": _model(0.2), "cofine-l0.1-s0": _model(0.1)}
    for m in models.values():
        m["levels"] = {k: dict(v) for k, v in m["levels"].items()}
        m["levels"]["0.96"]["full_sets"] = True  # as if D were too small for 1−α = 0.96
    agg = aggregate(models, {Group("ua"): ["ua-l0-s0"], Group("cofine", 0.1): ["cofine-l0.1-s0"]}, "std")
    tables = build_tables(agg, 0.95, [0.85, 0.96], 0.1)
    t2 = render_table("table2", tables["table2"], 0.95)
    assert "| 96% | UA † |" in t2 and "|  | Ours † |" in t2 and "| 85% | UA |" in t2
    assert "† k = ⌈(D+1)(1−α)⌉ exceeds the D calibration scenarios" in t2
    assert "†" not in render_table("table1", tables["table1"], 0.95)


def test_comparison_with_the_paper_files_each_finding_by_the_runs_numbers():
    from cofine.experiments.verdict import compare_with_paper

    res = _results()
    agree, differ, why = compare_with_paper(res)
    text = " ".join(agree)
    # the config names 3 seeds, the hand-made rows have one: said so
    assert "CoFine's sets are smaller than UA's at 1−α = 0.95 (Table 1): −8.33 % (one seed), paper −2.54 %" in text
    assert "UI is the worst fine-tuned method" in text and "coverage holds the 95.0 % target" in text
    assert differ == [] and why == ""  # the hand-made models carry no argmax counts
    # flip: UA better than Ours, coverage below target, one action ranked first everywhere
    res_models = {"ua-l0-s0": _model(0.1), "ui-s0": _model(0.9), "cofine-l0.1-s0": _model(0.2)}
    for m in res_models.values():
        m["levels"] = {k: {**v, "val": {**v["val"], "coverage": 0.90}} for k, v in m["levels"].items()}
        m["argmax_counts"] = {"val": [0, 0, 100, 0, 0, 0]}
        m["expert_counts"] = {"val": [20, 20, 57, 3, 0, 0]}
    res2 = {**res, **_numbers(res_models)}
    agree, differ, why = compare_with_paper(res2)
    text = " ".join(differ)
    assert "CoFine's sets are not smaller than UA's at 1−α = 0.95 (Table 1): +9.09 % (one seed)" in text
    assert "coverage came out below the 95.0 % target: 90.0 % (UA, 4.6 s.e. below)" in text and "n = 400 validation" in text
    assert "(UA's at 100; CoFine's at 100 of the 100 validation steps" in why
    assert "“go forward”, the expert's action at 57.0 % of them" in why


def test_the_help_rate_sentence_says_whether_the_paired_interval_decides_it():
    from cofine.experiments.verdict import compare_with_paper

    res = _results()
    assert "interval" not in " ".join(compare_with_paper(res)[0])  # no differences: the point estimates only
    ci = {"diff": -0.1, "lo": -0.25, "hi": 0.05, "level": 0.95, "n_boot": 1000, "metric": "help_rate"}
    res["tables"]["table1"]["differences"] = {"a": "ua", "b": "cofine-l0.1", "seeds": 1, "ci": {"help_rate": ci}}
    agree = " ".join(compare_with_paper(res)[0])
    assert "paired 95% interval of the difference [-25.0, +5.0] points includes 0, so this run does not decide it" in agree
    ci.update(hi=-0.02)
    agree = " ".join(compare_with_paper(res)[0])
    assert "[-25.0, -2.0] points excludes 0" in agree and "does not decide" not in agree
