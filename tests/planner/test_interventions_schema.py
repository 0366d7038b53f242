"""The interventions log reader checks every field the summary reads: a missing field, a swapped type or
a negative count is one CofineError naming file:line (CLI: one line, exit 2), never a KeyError traceback
or a "help rate: -500.0 %"."""

from __future__ import annotations

import json

import pytest

from cofine.cli.main import main
from cofine.errors import CofineError
from cofine.planner.interventions import KIND_ANSWER, KIND_EPISODE, read_log, summarize_log

ANSWER = {"kind": KIND_ANSWER, "schema": 1, "run": "r1", "source": "terminal", "time": "2026-12-15T20:17:51+00:00",
          "scenario": "s0", "env_id": "cofine/BabyAI-GoTo-v0", "seed": 1, "step": 0, "mission": "go",
          "probs": [0.5, 0.5, 0, 0, 0, 0], "prediction_set": [0, 1], "outcome": "chose", "choice": 1,
          "in_set": True, "expert_action": 1, "agrees_with_expert": True, "response_s": 1.5}  # fmt: skip
EPISODE = {"kind": KIND_EPISODE, "schema": 1, "run": "r1", "source": "terminal", "time": "2026-12-15T20:18:00+00:00",
           "scenario": "s0", "env_id": "cofine/BabyAI-GoTo-v0", "seed": 1, "outcome": "success", "success": True,
           "n_steps": 4, "n_help_requests": 1, "n_helped": 1}  # fmt: skip


def _write(path, *lines):
    path.write_text("".join((x if isinstance(x, str) else json.dumps(x)) + "\n" for x in lines))
    return path


def test_a_valid_log_summarises(tmp_path):
    s = summarize_log(read_log(_write(tmp_path / "log.jsonl", ANSWER, EPISODE)))
    assert s["help_rate"] == 0.25 and s["n_chosen"] == 1


BAD = [
    ("answer", {"outcome": None}), ("answer", {"outcome": "maybe"}), ("answer", {"in_set": "no"}),
    ("answer", {"choice": [1]}), ("answer", {"choice": -1}), ("answer", {"choice": "1"}),
    ("answer", {"response_s": "1.5"}), ("answer", {"response_s": -3}), ("answer", {"prediction_set": "01"}),
    ("answer", {"run": 7}), ("answer", {"outcome": "halted"}), ("answer", {"choice": None}),
    ("episode", {"n_steps": "4"}), ("episode", {"n_steps": -4}), ("episode", {"n_help_requests": -20}),
    ("episode", {"n_help_requests": 5}), ("episode", {"n_helped": 2}), ("episode", {"success": "yes"}),
    ("episode", {"outcome": 3}), ("episode", {"n_steps": 4.0}),
]  # fmt: skip


@pytest.mark.parametrize("kind,change", BAD)
def test_swapped_or_out_of_range_field(kind, change, tmp_path):
    line = {**(ANSWER if kind == "answer" else EPISODE), **change}
    p = _write(tmp_path / "log.jsonl", ANSWER, EPISODE, line, EPISODE)
    with pytest.raises(CofineError, match=f"{p}:3: .*'?({'|'.join(change)})"):
        read_log(p)


@pytest.mark.parametrize("key", ["n_steps", "outcome", "n_help_requests", "success", "run"])
def test_missing_field(key, tmp_path):
    line = {k: v for k, v in EPISODE.items() if k != key}
    p = _write(tmp_path / "log.jsonl", line)
    with pytest.raises(CofineError, match=f"lacks '{key}'"):
        read_log(p)


@pytest.mark.parametrize("value", ["NaN", "Infinity", "1e999", "-" + "1" * 200])
def test_non_finite_numbers(value, tmp_path):
    p = _write(tmp_path / "log.jsonl", json.dumps(ANSWER).replace('"response_s": 1.5', f'"response_s": {value}'),
               EPISODE)  # fmt: skip
    with pytest.raises(CofineError, match="log.jsonl:1 is refused"):
        read_log(p)


def test_cli_gives_one_line(tmp_path, capsys):
    p = _write(tmp_path / "log.jsonl", ANSWER, {**EPISODE, "n_help_requests": -20})
    assert main(["interventions", str(p)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("cofine: error: ") and "n_help_requests" in err[0], err
