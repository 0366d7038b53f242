"""Where a run agrees with the paper and where it does not, as sentences built from results.json.

Each check compares one of the paper's findings (§4.2–4.4: fine-tuning shrinks the sets; CoFine's sets and
help rate are below UA's in Tables 1–4; UI collapses; coverage stays near 1−α) with the run's own numbers,
and files the sentence under "agrees" or "does not". Nothing here is typed in: every number comes from
``results`` (the run) or :mod:`cofine.experiments.paper_reference` (the paper, quoted).
"""

from __future__ import annotations

import math

from cofine.actions import ACTIONS
from cofine.conformal.bootstrap import DifferenceCI
from cofine.experiments.analysis import Analysis, Row, Table
from cofine.experiments.paper_reference import PAPER_REL, PAPER_TABLE1_VALUES
from cofine.experiments.sweep import Group

UA, UI, PRE = Group("ua"), Group("ui"), Group("pretrained")


def _pct(x: float | None) -> str:
    return "n/a" if x is None else f"{x:+.2f} %".replace("-", "−")


def _rate(x: float) -> str:
    return f"{100 * x:.1f} %"


def _rows(table: Table | None) -> dict[Group, Row]:
    return table.by_group() if table is not None else {}


def _mean(row: Row, metric: str) -> float:
    return float(row.stats[metric].mean)


def _seed_range(row: Row, metric: str = "set_size") -> str:
    stat = row.stats[metric]
    return f"{stat.min:.3f}–{stat.max:.3f}" if row.n_seeds > 1 else f"{stat.mean:.3f} (one seed)"


def _span(values: list[float]) -> str:
    lo, hi = _rate(min(values)), _rate(max(values))
    return lo if lo == hi else f"{lo}–{hi}"


def _rel_checks(
    pairs: list[tuple[str, Row, float | None]], what: str, many_seeds: bool = True
) -> tuple[list[str], list[str]]:
    """(label, row, paper rel %) -> an agree and a disagree sentence on Ours' set size against UA;
    ``many_seeds``: the run has several seeds, so a one-seed row is said to be one."""
    smaller, larger = [], []
    for item in pairs:
        (smaller if (item[1].rel or {}).get("set_size", 0.0) < 0 else larger).append(item)

    def listing(items):
        return "; ".join(
            (f"{lab} " if lab else "")
            + _pct(r.rel["set_size"])
            + (" (one seed)" if many_seeds and r.n_seeds == 1 else "")
            + (" (full sets, k > D)" if r.full_sets else "")
            + (f", paper {_pct(p)}" if p is not None else "")
            for lab, r, p in items
        )

    agree = [f"CoFine's sets are smaller than UA's {what}: {listing(smaller)}"] if smaller else []
    differ = [f"CoFine's sets are not smaller than UA's {what}: {listing(larger)}"] if larger else []
    return agree, differ


def _set_size_checks(t: dict[str, Table], main: Group, many: bool) -> tuple[list[str], list[str]]:
    agree: list[str] = []
    differ: list[str] = []
    t1 = _rows(t["table1"])
    cov = t["table1"].coverage_target
    if PRE in t1 and UA in t1 and main in t1:
        pre, ua, ours = (_mean(t1[g], "set_size") for g in (PRE, UA, main))
        p = PAPER_TABLE1_VALUES
        s = (
            f"set size of the pre-trained model {pre:.3f}, fine-tuned UA {ua:.3f}, CoFine {ours:.3f} (paper "
            f"{p['pretrained']['set_size']:.3f} → {p['ua']['set_size']:.3f} / {p['ours']['set_size']:.3f})"
        )
        (agree if max(ua, ours) < pre else differ).append(
            ("fine-tuning shrinks the prediction sets: " if max(ua, ours) < pre else "fine-tuning does not "
             "shrink the prediction sets of every method: ") + s
        )
    seeds = f" — per seed {_seed_range(t1[main])} against UA's {_seed_range(t1[UA])}" if many and UA in t1 and main in t1 else ""
    checks = [([("", t1[main], PAPER_REL["table1"]["set_size"])] if UA in t1 and main in t1 else [],
               f"at 1−α = {cov:g} (Table 1)", seeds)]
    blocks = [(lvl, {r.group: r for r in rows}.get(main)) for lvl, rows in t["table2"].blocks]
    checks.append(([(f"{lvl:g}", r, PAPER_REL["table2"].get(round(lvl, 4), {}).get("set_size")) for lvl, r in blocks
                    if r], "at the test-time levels 1−α of Table 2", ""))
    checks.append(([(r.label, r, PAPER_REL["table3"].get(round(r.group.lam, 4), {}).get("set_size"))
                    for r in t["table3"].rows if r.group.method == "cofine"], "for the λ of Table 3", ""))
    t4 = _rows(t.get("table4"))
    checks.append(([("D′", t4[main], PAPER_REL["table4"]["set_size"])] if main in t4 else [],
                   "on the OOD scenarios (Table 4)", ""))
    for pairs, what, tail in checks:
        a, d = _rel_checks(pairs, what, many)
        agree += [x + tail for x in a]
        differ += [x + tail for x in d]
    return agree, differ


def _ui_check(t1: dict[Group, Row], main: Group) -> tuple[list[str], list[str]]:
    if UI not in t1 or UA not in t1 or main not in t1:
        return [], []
    ui = t1[UI]
    worst = _mean(ui, "set_size") > max(_mean(t1[UA], "set_size"), _mean(t1[main], "set_size"))
    s = (
        f"UI (ConfTr) set size {_mean(ui, 'set_size'):.3f} (per seed {_seed_range(ui)}) against UA "
        f"{_mean(t1[UA], 'set_size'):.3f} and CoFine {_mean(t1[main], 'set_size'):.3f}; the paper reports UI "
        "collapsing to full sets (size 6)"
    )
    return ([f"UI is the worst fine-tuned method: {s}"], []) if worst else ([], [f"UI is not the worst: {s}"])


def _help_checks(t1: dict[Group, Row], main: Group, differences: dict | None) -> tuple[list[str], list[str]]:
    if UA not in t1 or main not in t1:
        return [], []
    ua, ours = t1[UA], t1[main]
    p = PAPER_TABLE1_VALUES
    helps = [_mean(r, "help_rate") for g, r in t1.items() if g != PRE]
    vers = [_mean(r, "verification_rate") for g, r in t1.items() if g != PRE]
    paper = (
        f"paper {_rate(p['ua']['help_rate'])} / {_rate(p['ours']['help_rate'])} help and "
        f"{_rate(p['ua']['verification_rate'])} / {_rate(p['ours']['verification_rate'])} verification for "
        f"UA / CoFine, {_pct(PAPER_REL['table1']['help_rate'])} help"
    )
    if min(helps) >= 0.95:
        return [], [
            f"the robot still asks for help almost everywhere: help rate {_span(helps)} and verification rate "
            f"{_span(vers)} for every fine-tuned method ({paper}), "
            "so the paper's headline help-rate gain cannot show at this scale"
        ]
    rel = (ours.rel or {}).get("help_rate")
    s = f"CoFine's help rate {_rate(_mean(ours, 'help_rate'))} against UA's {_rate(_mean(ua, 'help_rate'))}, {_pct(rel)} ({paper})"
    ci = (differences or {}).get("ci", {}).get("help_rate")
    if ci is not None:  # Table 1's paired bootstrap interval decides whether the difference is shown
        shown = DifferenceCI(**ci).excludes_zero()
        s += (f"; paired {ci['level']:.0%} interval of the difference [{100 * ci['lo']:+.1f}, {100 * ci['hi']:+.1f}] "
              f"points {'excludes' if shown else 'includes'} 0" + ("" if shown else ", so this run does not decide it"))
    return ([f"CoFine asks for help less often: {s}"], []) if rel is not None and rel < 0 else ([], [f"CoFine does not ask less: {s}"])


def _coverage_checks(t1: dict[Group, Row], main: Group, target: float, n_val: int) -> tuple[list[str], list[str]]:
    se = math.sqrt(target * (1 - target) / max(1, n_val))
    low, ok = [], []
    for g, lab in ((UA, "UA"), (main, "CoFine")):
        if g in t1:
            c = _mean(t1[g], "coverage")
            if c < target:
                low.append(f"{_rate(c)} ({lab}, {(target - c) / se:.1f} s.e. below)")
            else:
                ok.append(f"{_rate(c)} ({lab})")
    p = PAPER_TABLE1_VALUES
    agree = [f"coverage holds the {_rate(target)} target: {', '.join(ok)}"] if ok else []
    differ = (
        [f"coverage came out below the {_rate(target)} target: {', '.join(low)}; one binomial s.e. is "
         f"{100 * se:.1f} points at n = {n_val} validation scenarios, and the seeds share one calibration and "
         f"validation draw (paper: {_span([p['ua']['coverage'], p['ours']['coverage']])} for both)"]
        if low else []
    )
    return agree, differ


def prior_diagnosis(a: Analysis, main: Group) -> str:
    """A sentence when fine-tuned models rank one action first at ≥ 90 % of the validation steps."""
    models = a.models
    parts, total, expert_share, action = [], 0, 0.0, None
    for g, lab in ((UA, "UA"), (main, "CoFine")):
        names = a.groups[g].models if g in a.groups else []
        counts = [models[n]["argmax_counts"]["val"] for n in names if "argmax_counts" in models.get(n, {})]
        if not counts:
            continue
        total = sum(counts[0])
        tops = [max(c) for c in counts]
        action = max(range(len(counts[0])), key=lambda a: sum(c[a] for c in counts))
        expert = models[names[0]]["expert_counts"]["val"]
        expert_share = expert[action] / max(1, sum(expert))
        parts.append((lab, tops))
    if not parts or all(max(t) < 0.9 * total for _, t in parts):
        return ""
    per = "; ".join(f"{lab}'s at {' / '.join(str(x) for x in tops)}" for lab, tops in parts)
    return (
        f"In the scores, the fine-tuned models mostly rank one action first ({per} of the {total} validation "
        f"steps; mostly “{ACTIONS[action]}”, the expert's action at {_rate(expert_share)} of them): they learned "
        "mainly the action prior rather than the scenes, so differences between methods are differences between "
        "models of the prior."
    )


def compare_with_paper(results: dict, analysis: Analysis | None = None) -> tuple[list[str], list[str], str]:
    """(agrees, does not, diagnosis) sentences for a run's results (``analysis``: their typed form, else
    read from ``results``), against the paper's Tables 1–4."""
    cfg, res = results["config"], analysis or Analysis.from_json(results)
    main = Group("cofine", cfg["methods"]["main_lambda"])
    t1 = _rows(res.tables["table1"])
    target = res.tables["table1"].coverage_target
    agree, differ = _set_size_checks(res.tables, main, len(cfg["methods"]["seeds"]) > 1)
    for a, d in (
        _ui_check(t1, main),
        _help_checks(t1, main, res.tables["table1"].differences),
        _coverage_checks(t1, main, target, cfg["data"]["n_val"]),
    ):
        agree, differ = agree + a, differ + d
    return agree, differ, prior_diagnosis(res, main)


def render_comparison(results: dict, analysis: Analysis | None = None) -> str:
    """Markdown: the two lists (agrees / does not) and the diagnosis, for the README block and REPORT.md."""
    agree, differ, why = compare_with_paper(results, analysis)
    lines = ["Where the effect agrees with the paper (computed from this run's results.json):", ""]
    lines += [f"- {s}." for s in agree] or ["- nothing of the checks in `cofine.experiments.verdict`."]
    lines += ["", "Where it does not:", ""]
    lines += [f"- {s}." for s in differ] or ["- nothing of the checks in `cofine.experiments.verdict`."]
    if why:
        lines += ["", why]
    return "\n".join(lines) + "\n"


__all__ = ["compare_with_paper", "prior_diagnosis", "render_comparison"]
