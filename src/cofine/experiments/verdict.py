"""Where a run agrees with the paper and where it does not, as sentences built from results.json.

Each check compares one of the paper's findings (§4.2–4.4: fine-tuning shrinks the sets; CoFine's sets and
help rate are below UA's in Tables 1–4; UI collapses; coverage stays near 1−α) with the run's own numbers
and returns :data:`Finding` s: (agrees with the paper, sentence). Nothing here is typed in: every number
comes from ``results`` (the run) or :mod:`cofine.experiments.paper_reference` (the paper, quoted).
"""

from __future__ import annotations

import math

from cofine.actions import ACTIONS
from cofine.conformal.bootstrap import DifferenceCI
from cofine.experiments.analysis import Analysis, Row, Table
from cofine.experiments.paper_reference import PAPER_REL, PAPER_TABLE1_VALUES
from cofine.experiments.sweep import Group

UA, UI, PRE = Group("ua"), Group("ui"), Group("pretrained")
Finding = tuple[bool, str]  # (agrees with the paper, the sentence)


def _pct(x: float | None) -> str:
    return "n/a" if x is None else f"{x:+.2f} %".replace("-", "−")


def _rate(x: float) -> str:
    return f"{100 * x:.1f} %"


def _span(values: list[float]) -> str:
    lo, hi = _rate(min(values)), _rate(max(values))
    return lo if lo == hi else f"{lo}–{hi}"


def _mean(row: Row, metric: str) -> float:
    return float(row.stats[metric].mean)


def _seed_range(row: Row) -> str:
    stat = row.stats["set_size"]
    return f"{stat.min:.3f}–{stat.max:.3f}" if row.n_seeds > 1 else f"{stat.mean:.3f} (one seed)"


def _rows(table: Table | None) -> dict[Group, Row]:
    return table.by_group() if table is not None else {}


def _smaller_sets(items: list[tuple[str, Row, float | None]], what: str, many: bool, tail: str = "") -> list[Finding]:
    """CoFine's set size against UA's for (label, row, the paper's relative change %) items: one sentence
    for the items where it is smaller, one for the rest; ``many``: a one-seed row in a several-seed run
    is said to be one."""
    def item(label: str, r: Row, paper: float | None) -> str:
        return ((f"{label} " if label else "") + _pct(r.rel["set_size"])
                + (" (one seed)" if many and r.n_seeds == 1 else "")
                + (" (full sets, k > D)" if r.full_sets else "")
                + (f", paper {_pct(paper)}" if paper is not None else ""))

    out = []
    for smaller in (True, False):
        said = [item(*x) for x in items if ((x[1].rel or {}).get("set_size", 0.0) < 0) == smaller]
        if said:
            out.append((smaller, f"CoFine's sets are {'' if smaller else 'not '}smaller than UA's {what}: "
                                 f"{'; '.join(said)}{tail}"))
    return out


def _set_size_findings(t: dict[str, Table], main: Group, many: bool) -> list[Finding]:
    """Fine-tuning shrinks the sets (Table 1), and CoFine's are smaller than UA's in each of Tables 1–4."""
    t1, t4, p = _rows(t["table1"]), _rows(t.get("table4")), PAPER_TABLE1_VALUES
    out: list[Finding] = []
    if PRE in t1 and UA in t1 and main in t1:
        pre, ua, ours = (_mean(t1[g], "set_size") for g in (PRE, UA, main))
        shrinks = max(ua, ours) < pre
        out.append((shrinks, ("fine-tuning shrinks the prediction sets: " if shrinks else
                              "fine-tuning does not shrink the prediction sets of every method: ")
                    + f"set size of the pre-trained model {pre:.3f}, fine-tuned UA {ua:.3f}, CoFine {ours:.3f} (paper "
                      f"{p['pretrained']['set_size']:.3f} → {p['ua']['set_size']:.3f} / {p['ours']['set_size']:.3f})"))
    if UA in t1 and main in t1:
        seeds = f" — per seed {_seed_range(t1[main])} against UA's {_seed_range(t1[UA])}" if many else ""
        out += _smaller_sets([("", t1[main], PAPER_REL["table1"]["set_size"])],
                             f"at 1−α = {t['table1'].coverage_target:g} (Table 1)", many, seeds)
    out += _smaller_sets([(f"{lvl:g}", r, PAPER_REL["table2"].get(round(lvl, 4), {}).get("set_size"))
                          for lvl, rows in t["table2"].blocks for r in rows if r.group == main],
                         "at the test-time levels 1−α of Table 2", many)
    out += _smaller_sets([(r.label, r, PAPER_REL["table3"].get(round(r.group.lam, 4), {}).get("set_size"))
                          for r in t["table3"].rows if r.group.method == "cofine"], "for the λ of Table 3", many)
    if main in t4:
        out += _smaller_sets([("D′", t4[main], PAPER_REL["table4"]["set_size"])],
                             "on the OOD scenarios (Table 4)", many)
    return out


def _ui_findings(t1: dict[Group, Row], main: Group) -> list[Finding]:
    """UI (ConfTr) is the worst fine-tuned method; the paper has it collapse to full sets."""
    if UI not in t1 or UA not in t1 or main not in t1:
        return []
    ui, ua, ours = (_mean(t1[g], "set_size") for g in (UI, UA, main))
    worst = ui > max(ua, ours)
    return [(worst, f"UI {'is the worst fine-tuned method' if worst else 'is not the worst'}: UI (ConfTr) set size "
                    f"{ui:.3f} (per seed {_seed_range(t1[UI])}) against UA {ua:.3f} and CoFine {ours:.3f}; the paper "
                    "reports UI collapsing to full sets (size 6)")]


def _help_findings(t1: dict[Group, Row], main: Group, differences: dict | None) -> list[Finding]:
    """CoFine asks for help less often than UA (Table 1), decided by the paired interval where there is one."""
    if UA not in t1 or main not in t1:
        return []
    p, ours = PAPER_TABLE1_VALUES, t1[main]
    paper = (f"paper {_rate(p['ua']['help_rate'])} / {_rate(p['ours']['help_rate'])} help and "
             f"{_rate(p['ua']['verification_rate'])} / {_rate(p['ours']['verification_rate'])} verification for "
             f"UA / CoFine, {_pct(PAPER_REL['table1']['help_rate'])} help")
    helps = [_mean(r, "help_rate") for g, r in t1.items() if g != PRE]
    if min(helps) >= 0.95:
        vers = [_mean(r, "verification_rate") for g, r in t1.items() if g != PRE]
        return [(False, f"the robot still asks for help almost everywhere: help rate {_span(helps)} and verification "
                        f"rate {_span(vers)} for every fine-tuned method ({paper}), so the paper's headline help-rate "
                        "gain cannot show at this scale")]
    rel = (ours.rel or {}).get("help_rate")
    s = (f"CoFine's help rate {_rate(_mean(ours, 'help_rate'))} against UA's {_rate(_mean(t1[UA], 'help_rate'))}, "
         f"{_pct(rel)} ({paper})")
    ci = (differences or {}).get("ci", {}).get("help_rate")
    if ci is not None:
        shown = DifferenceCI(**ci).excludes_zero()
        s += (f"; paired {ci['level']:.0%} interval of the difference [{100 * ci['lo']:+.1f}, {100 * ci['hi']:+.1f}] "
              f"points {'excludes' if shown else 'includes'} 0" + ("" if shown else ", so this run does not decide it"))
    less = rel is not None and rel < 0
    return [(less, f"CoFine {'asks for help less often' if less else 'does not ask less'}: {s}")]


def _coverage_findings(t1: dict[Group, Row], main: Group, target: float, n_val: int) -> list[Finding]:
    """Coverage holds 1−α (the paper's does, Table 1); below it is said in binomial standard errors."""
    se = math.sqrt(target * (1 - target) / max(1, n_val))
    covs = [(lab, _mean(t1[g], "coverage")) for g, lab in ((UA, "UA"), (main, "CoFine")) if g in t1]
    ok = [f"{_rate(c)} ({lab})" for lab, c in covs if c >= target]
    low = [f"{_rate(c)} ({lab}, {(target - c) / se:.1f} s.e. below)" for lab, c in covs if c < target]
    paper = _span([PAPER_TABLE1_VALUES[m]["coverage"] for m in ("ua", "ours")])
    out = [(True, f"coverage holds the {_rate(target)} target: {', '.join(ok)}")] if ok else []
    if low:
        out.append((False, f"coverage came out below the {_rate(target)} target: {', '.join(low)}; one binomial s.e. "
                           f"is {100 * se:.1f} points at n = {n_val} validation scenarios, and the seeds share one "
                           f"calibration and validation draw (paper: {paper} for both)"))
    return out


def prior_diagnosis(a: Analysis, main: Group) -> str:
    """A sentence when fine-tuned models rank one action first at ≥ 90 % of the validation steps."""
    parts, total, expert_share, action, total_positions = [], 0, 0.0, 0, 0
    for g, lab in ((UA, "UA"), (main, "CoFine")):
        names = a.groups[g].models if g in a.groups else []
        counts = [a.models[n]["argmax_counts"]["val"] for n in names if "argmax_counts" in a.models.get(n, {})]
        if not counts:
            continue
        total, total_positions = sum(counts[0]), len(counts[0])
        action = max(range(len(counts[0])), key=lambda i: sum(c[i] for c in counts))
        expert = a.models[names[0]]["expert_counts"]["val"]
        expert_share = expert[action] / max(1, sum(expert))
        parts.append((lab, [max(c) for c in counts]))
    if not parts or all(max(tops) < 0.9 * total for _, tops in parts):
        return ""
    per = "; ".join(f"{lab}'s at {' / '.join(str(x) for x in tops)}" for lab, tops in parts)
    return (
        f"In the scores, the fine-tuned models mostly rank one action first ({per} of the {total} validation "
        f"steps; mostly “{ACTIONS[action] if total_positions == len(ACTIONS) else f'position {action}'}”, the expert's action at {_rate(expert_share)} of them): they learned "
        "mainly the action prior rather than the scenes, so differences between methods are differences between "
        "models of the prior."
    )


def compare_with_paper(results: dict, analysis: Analysis | None = None) -> tuple[list[str], list[str], str]:
    """(agrees, does not, diagnosis) sentences for a run's results (``analysis``: their typed form, else
    read from ``results``), against the paper's Tables 1–4."""
    cfg, res = results["config"], analysis or Analysis.from_json(results)
    main, t1 = Group("cofine", cfg["methods"]["main_lambda"]), res.tables["table1"]
    rows = _rows(t1)
    findings = [
        *_set_size_findings(res.tables, main, len(cfg["methods"]["seeds"]) > 1),
        *_ui_findings(rows, main),
        *_help_findings(rows, main, t1.differences),
        *_coverage_findings(rows, main, t1.coverage_target, cfg["data"]["n_val"]),
    ]
    return [s for ok, s in findings if ok], [s for ok, s in findings if not ok], prior_diagnosis(res, main)


def render_comparison(results: dict, analysis: Analysis | None = None) -> str:
    """Markdown: the two lists (agrees / does not) and the diagnosis, for REPORT.md."""
    agree, differ, why = compare_with_paper(results, analysis)
    none = ["- nothing of the checks in `cofine.experiments.verdict`."]
    lines = ["Where the effect agrees with the paper (computed from this run's results.json):", ""]
    lines += [f"- {s}." for s in agree] or none
    lines += ["", "Where it does not:", ""]
    lines += [f"- {s}." for s in differ] or none
    return "\n".join(lines + (["", why] if why else [])) + "\n"


__all__ = ["Finding", "compare_with_paper", "prior_diagnosis", "render_comparison"]
