"""Paper-layout tables from hand-made numbers: relative change arithmetic, spread, bold, Table 2 blocks."""

from __future__ import annotations

import pytest

from cofine.experiments.analysis import aggregate, build_tables, rel_change, stats
from cofine.experiments.sweep import Group
from cofine.experiments.tables import fmt_cell, fmt_rel, render_table


def _model(set_size, help_rate, coverage, verif):
    m = {"set_size": set_size, "help_rate": help_rate, "coverage": coverage, "verification_rate": verif}
    m.update(top1_step_accuracy=0.5, autonomous_success_rate=0.4, empty_step_rate=0.0, n_scenarios=10)
    lvl = {"delta": 0.2, "val": {**m, "per_family": {"GoTo": dict(m)}}}
    curve = {
        "coverage_target": [0.9, 0.95],
        "val": {k: [0.1, 0.2] for k in ("help_rate", "set_size", "coverage", "verification_rate")},
    }
    return {
        "levels": {"0.95": lvl, "0.85": lvl},
        "curve": curve,
        "set_size_hist": {"val": [0, 9, 1, 0, 0, 0, 0]},
    }


def test_relative_change_matches_the_papers_table1():
    # paper Table 1 prints UA 1.138 and Ours 1.109 (-2.54%) — from unrounded means; check the arithmetic
    assert rel_change(1.109, 1.138) == pytest.approx(-2.5483, abs=1e-3)
    assert fmt_rel(rel_change(0.498, 0.412)) == " (+20.87%)"
    assert fmt_rel(rel_change(0.987, 0.987)) == " (+0%)"
    assert fmt_rel(rel_change(0.1, 0.0)) == " (n/a)"
    assert rel_change(0.0, 0.0) == 0.0


def test_cells_spread_and_bold():
    st = stats([1.100, 1.118], "std")
    assert st.mean == pytest.approx(1.109) and st.std == pytest.approx(0.012728, abs=1e-5)
    # set size: lower is better -> bold when the change is negative
    assert fmt_cell(st, "size", -2.54, -1, True) == "**1.109** ± 0.013 (-2.54%)"
    hr = stats([0.095, 0.099], "std")
    assert fmt_cell(hr, "pct", -23.67, -1, True) == "**9.7%** ± 0.3 (-23.67%)"
    # verification rate: higher is better -> a drop is not bold
    assert fmt_cell(stats([0.4], "std"), "pct", -3.0, +1, True) == "40.0% (-3.00%)"
    mm = stats([0.40, 0.46, 0.43], "minmax")
    assert fmt_cell(mm, "pct", None, +1, False) == "43.0% [40.0–46.0]"


def test_tables_from_a_hand_made_results_dict():
    models = {
        "pretrained": _model(6.0, 1.0, 1.0, 0.0),
        "ua-l0-s0": _model(1.130, 0.125, 0.987, 0.410),
        "ua-l0-s1": _model(1.146, 0.129, 0.987, 0.414),
        "cofine-l0.1-s0": _model(1.100, 0.095, 0.987, 0.49),
        "cofine-l0.1-s1": _model(1.118, 0.099, 0.987, 0.506),
        "cofine-l0.3-s0": _model(1.120, 0.110, 0.990, 0.47),
    }
    groups = {
        Group("pretrained"): ["pretrained"],
        Group("ua"): ["ua-l0-s0", "ua-l0-s1"],
        Group("cofine", 0.1): ["cofine-l0.1-s0", "cofine-l0.1-s1"],
        Group("cofine", 0.3): ["cofine-l0.3-s0"],
    }
    agg = aggregate(models, groups, "std")
    tables = build_tables(agg, 0.95, [0.85], 0.1)
    t1 = tables["table1"].rows
    assert [r.label for r in t1] == ["Pre-trained", "UA", "Ours (λ=0.1)"]  # no UI group -> no UI row
    assert t1[2].rel["set_size"] == pytest.approx((1.109 - 1.138) / 1.138 * 100)
    assert t1[2].rel["help_rate"] == pytest.approx((0.097 - 0.127) / 0.127 * 100)
    assert t1[0].rel is None and t1[1].rel is None
    text = render_table("table1", tables["table1"], 0.95, 400)
    lines = text.splitlines()
    assert lines[0].startswith("**Table 1.** Comparative evaluations using 1−α = 0.95")
    assert "| Method | Set Size ↓ | Help Rate ↓ | Coverage | Verification Rate ↑ |" in lines
    assert "| Pre-trained | 6.000 | 100.0% | 100.0% | 0.0% |" in lines
    assert "| UA | 1.138 ± 0.011 | 12.7% ± 0.3 | 98.7% ± 0.0 | 41.2% ± 0.3 |" in lines
    ours = next(ln for ln in lines if ln.startswith("| Ours"))
    assert "**1.109** ± 0.013 (-2.55%)" in ours and "**9.7%** ± 0.3 (-23.62%)" in ours and "(+0%)" in ours
    assert "**49.8%** ± 1.1 (+20.87%)" in ours
    # Table 3: UA then λ in the paper's descending order; one-seed rows carry no spread
    t3 = render_table("table3", tables["table3"], 0.95)
    rows3 = [ln.split(" | ")[0] for ln in t3.splitlines() if ln.startswith("| ") and "Method" not in ln]
    assert rows3 == ["| UA", "| λ=0.3 (1 seed)", "| λ=0.1"]  # fewer seeds than the table's most: said
    assert "| λ=0.3 (1 seed) | **1.120** (-1.58%)" in t3
    # Table 2: the 1−α label only on the first row of each block
    t2 = render_table("table2", tables["table2"], 0.95)
    body = [ln for ln in t2.splitlines() if ln.startswith("| ") and "Method" not in ln]
    assert body[0].startswith("| 85% | UA |") and body[1].startswith("|  | Ours |")


def test_family_plot_error_bars_follow_the_spread():
    from cofine.experiments.plots import error_bar

    assert error_bar(stats([0.40, 0.46, 0.43], "minmax")) == pytest.approx((0.03, 0.03))
    assert error_bar(stats([0.40, 0.50, 0.42], "minmax")) == pytest.approx((0.04, 0.06))
    sd = stats([0.40, 0.50, 0.42], "std").std
    assert error_bar(stats([0.40, 0.50, 0.42], "std")) == pytest.approx((sd, sd))


def test_the_papers_table1_is_rendered_from_its_numbers_as_the_paper_prints_it():
    from cofine.experiments.paper_reference import paper_table1

    assert paper_table1().splitlines() == [
        "| Method | Set Size ↓ | Help Rate ↓ | Coverage | Verification Rate ↑ |",
        "|:--|--:|--:|--:|--:|",
        "| Pre-trained | 6.000 | 100% | 100% | 0% |",
        "| UA | 1.138 | 12.7% | 98.7% | 41.2% |",
        "| Ours (λ=0.1) | **1.109** (-2.54%) | **9.7%** (-23.67%) | 98.7% (+0%) | **49.8%** (+21.05%) |",
    ]


def test_group_and_model_names_round_trip():
    from cofine.experiments.sweep import Model

    assert [Model("ua", 0.0, 1).name, Model("ui", None, 0).name, Model("cofine", 0.1, 2).name] == [
        "ua-l0-s1", "ui-s0", "cofine-l0.1-s2"]
    assert Model("cofine", 0.1, 2).group == Group("cofine", 0.1) and Model("ui", 1.0, 0).group == Group("ui")
    for g in (Group("pretrained"), Group("ua"), Group("ui"), Group("cofine", 0.3)):
        assert Group.parse(g.key) == g
    assert Group("cofine", 0.3).label == "CoFine λ=0.3" and Group("ua").label == "UA"
