"""The generic planner loop over a non-BabyAI Task whose K changes from step to step (2, 4, 17 options).

The tiny random-weight model (real Gemma tokenizer) scores the steps through ``cofine.scoring.Scorer``;
the oracle answers. Then the terminal and web helpers' display of a step's own labelled options, the
step records' JSON form and the log line of another task's options.
"""

from __future__ import annotations

import doctest
import io
import threading
import time

import numpy as np
import pytest

import cofine.planner.task
from cofine.conformal import Calibration, prediction_sets
from cofine.conformal.predictor import ConformalPredictor
from cofine.errors import CofineError
from cofine.labels import labels_for
from cofine.planner import (
    HelpRequest,
    OracleHelper,
    StepRecord,
    Task,
    TerminalHelper,
    run_task,
    run_tasks,
    summarize,
)
from cofine.planner.batch import episode_from_dict
from cofine.planner.interventions import InterventionLog, LoggingHelper, read_log
from cofine.planner.loop import delta_of
from cofine.prompts import mcq_prompt
from cofine.scoring import Scorer
from cofine.webhelp import WebHelper

STEPS = (  # (question, options, the right option): K = 2, 4, 17
    ("Is the kettle on?", ("yes", "no"), 1),
    ("What do you pour first?", ("water", "milk", "tea leaves", "sugar"), 0),
    ("Which shelf holds the cups?", tuple(f"shelf {i}" for i in range(17)), 13),
)
KS = [len(o) for _, o, _ in STEPS]


class Kitchen:
    """A toy task: one episode of ``steps``; a wrong option ends it as a failure."""

    t, done, success = 0, False, False

    def __init__(self, steps=STEPS, name="kitchen-0"):
        self.steps, self.env_id = steps, name
        self.resets = 0

    def reset(self) -> None:
        self.t, self.done, self.success, self.chosen = 0, False, False, []
        self.resets += 1

    @property
    def prompt(self) -> str:
        question, options, _ = self.steps[self.t]
        return mcq_prompt(question, options)

    @property
    def options(self) -> tuple[str, ...]:
        return self.steps[self.t][1]

    def expert(self) -> int | None:
        return self.steps[self.t][2]

    def step(self, index: int) -> None:
        self.chosen.append(index)
        right = index == self.expert()
        self.t += 1
        self.done = not right or self.t == len(self.steps)
        self.success = right and self.done


def calibration(delta: float) -> Calibration:
    return Calibration(alpha=0.05, delta=delta, qhat=1 - delta, k=1, n=19, full_sets=False)


class Recording:
    """A helper that keeps every request and answers as the wrapped helper does."""

    def __init__(self, helper):
        self.helper, self.requests = helper, []

    def ask(self, request: HelpRequest) -> int | None:
        self.requests.append(request)
        return self.helper.ask(request)


@pytest.fixture(scope="module")
def scorer(tiny):
    return Scorer(tiny, progress=False)


def test_kitchen_is_a_task():
    assert isinstance(Kitchen(), Task)


def test_delta_zero_puts_every_option_of_the_step_in_the_set_and_the_oracle_answers(scorer):
    task, helper = Kitchen(), Recording(OracleHelper())
    ep = run_task(task, scorer, calibration(0.0), helper)
    assert task.resets == 1 and ep.outcome == "success" and ep.success
    assert [len(s.probs) for s in ep.steps] == KS  # each step scored over its own K
    for s, k in zip(ep.steps, KS, strict=True):
        assert np.isclose(sum(s.probs), 1.0, atol=1e-3) and min(s.probs) >= 0
        assert s.prediction_set == list(range(k))  # every option of that step, and only those
    # not a singleton: the helper was asked every step, shown that step's options and labels
    assert ep.n_help == ep.n_help_requests == 3 and [s.decision for s in ep.steps] == ["help"] * 3
    assert [r.options for r in helper.requests] == [o for _, o, _ in STEPS]
    assert [r.labels for r in helper.requests] == [labels_for(k) for k in KS]
    assert helper.requests[2].labels[13] == "N" and helper.requests[1].labels == ("0", "1", "2", "3")
    assert [r.prompt for r in helper.requests] == [mcq_prompt(q, o) for q, o, _ in STEPS]
    assert helper.requests[2].history_names == ("no", "water")
    # the loop followed the helper's choice
    assert task.chosen == [a for _, _, a in STEPS] == [s.action for s in ep.steps]
    assert [s.expert_action for s in ep.steps] == [1, 0, 13]
    assert summarize([ep])["set_size"] == pytest.approx(np.mean(KS))


def test_singletons_act_alone_and_larger_sets_ask(scorer):
    """δ = the smallest per-step top score: no step is empty; the loop asks exactly where |C(t)| > 1."""
    tables = scorer.score_prompts([mcq_prompt(q, o) for q, o, _ in STEPS], num_options=KS)  # (3, 17)
    delta = float(min(np.nanmax(tables, axis=1)))
    sets = [
        np.flatnonzero(prediction_sets(row[None, :k], delta)[0]).tolist()
        for row, k in zip(tables, KS, strict=True)
    ]
    # the expert is each step's top option, so the oracle can always answer from the set
    steps = tuple((q, o, int(np.nanargmax(row))) for (q, o, _), row in zip(STEPS, tables, strict=True))
    task, helper = Kitchen(steps), Recording(OracleHelper())
    ep = run_task(task, scorer, delta, helper)
    assert ep.outcome == "success" and [s.prediction_set for s in ep.steps] == sets
    assert [s.decision for s in ep.steps] == ["help" if len(c) > 1 else "auto" for c in sets]
    assert [r.t for r in helper.requests] == [t for t, c in enumerate(sets) if len(c) > 1]
    assert any(len(c) == 1 for c in sets)  # the smallest top score makes its own step a singleton
    np.testing.assert_allclose([s.probs for s in ep.steps][2], tables[2], rtol=1e-6)


def test_a_predictor_with_delta_and_lockstep_tasks_of_mixed_k(scorer):
    cp = ConformalPredictor(alpha=0.05)
    cp.calibration = calibration(0.0)
    short = Kitchen(STEPS[2:], "kitchen-1")  # K = 17 only
    calls = []

    def score(prompts, num_options):
        calls.append(list(num_options))
        return scorer.score_prompts(prompts, num_options=num_options)

    eps = run_tasks([Kitchen(), short], score, cp, OracleHelper())
    assert [e.outcome for e in eps] == ["success", "success"] and [e.env_id for e in eps] == [
        "kitchen-0",
        "kitchen-1",
    ]
    assert calls == [[2, 17], [4], [17]]  # one batch per step, each prompt with its own K


def test_bad_tasks_scores_and_deltas_are_one_line_errors():
    class One(Kitchen):
        @property
        def options(self):
            return ("only",)

    def flat(prompts, num_options):
        return np.full((len(prompts), max(num_options)), 0.5)

    with pytest.raises(CofineError, match="step 0: 1 option"):
        run_task(One(), flat, 0.1, OracleHelper())
    with pytest.raises(CofineError, match=r"shape \(1, 2\) for 1 prompts of up to 4"):
        run_task(Kitchen(STEPS[1:]), lambda p, num_options: np.zeros((1, 2)), 0.1, OracleHelper())
    for bad in ("0.1", float("nan"), -0.5, object()):
        with pytest.raises(CofineError, match="δ"):
            delta_of(bad)
    assert delta_of(0) == 0.0 and delta_of(calibration(0.25)) == 0.25


def _request(k=17, candidates=(2, 13), expert=13):
    """Step 1 of a task without scene or mission: K shelves, two of them in C(t); "no" was chosen before."""
    options = tuple(f"shelf {i}" for i in range(k))
    probs = np.full(k, 0.5 / (k - 2))
    probs[list(candidates)] = 0.25
    prompt = mcq_prompt("Which shelf?", options)
    return HelpRequest(
        1,
        "",
        candidates,
        probs,
        expert,
        history=(1,),
        options=options,
        prompt=prompt,
        history_options=("no",),
    )


def test_terminal_shows_the_steps_labelled_options_and_reads_a_label():
    out, asked = io.StringIO(), []
    answers = iter(["z", "c"])
    assert TerminalHelper(read=lambda p: asked.append(p) or next(answers), out=out).ask(_request()) == 2
    text = out.getvalue()
    lines = [ln for ln in text.splitlines() if "confidence" in ln]
    assert len(lines) == 17 and [ln.split(":")[0].strip() for ln in lines[:3]] == ["* C", "* N", "A"]
    assert "  * N: shelf 13" in text and "    Q: shelf 16" in text and "toggle" not in text
    assert "  | Which shelf?" in text and "  | N: shelf 13" in text  # no scene, no mission: the prompt
    assert "actions so far (1): no" in text and asked[0].startswith(
        "Which action is right? [C/N in the set, any of A-Q"
    )
    assert "please type one of C/N (or another action A-Q)" in text  # "z" is no label of this step
    assert TerminalHelper(read=lambda p: "N", out=io.StringIO()).ask(_request()) == 13  # "N" is a label
    assert TerminalHelper(read=lambda p: "n", out=io.StringIO()).ask(_request()) is None  # "n": none
    out = io.StringIO()
    assert TerminalHelper(read=lambda p: "a", out=out).ask(_request()) == 0
    assert "a (shelf 0) is outside the set" in out.getvalue()
    out, asked = io.StringIO(), []
    answers = iter(["5", "none"])  # K = 4: digits 0-3, and 5 is none of them
    assert (
        TerminalHelper(read=lambda p: asked.append(p) or next(answers), out=out).ask(_request(4, (0, 3)))
        is None
    )
    assert "[0/3 in the set, any of 0-3" in asked[0]
    assert "please type one of 0/3 (or another action 0-3)" in out.getvalue()


def test_web_payload_shows_the_steps_options_and_refuses_an_index_it_lacks():
    helper = WebHelper(1)
    result = {}
    th = threading.Thread(target=lambda: result.update(a=helper.ask(_request(4, (0, 3), 3))), daemon=True)
    th.start()
    deadline = time.monotonic() + 10
    while helper.poll()["status"] != "asking":
        assert time.monotonic() < deadline, "the question was never published"
        time.sleep(0.01)
    qs = helper.poll()["question"]
    assert [(o["label"], o["name"]) for o in qs["options"]] == [
        ("0", "shelf 0"),
        ("3", "shelf 3"),
        ("1", "shelf 1"),
        ("2", "shelf 2"),
    ]
    assert qs["history"] == ["no"] and qs["prompt"].startswith("Which shelf?") and not qs["has_frame"]
    assert helper.answer(qs["id"], 4) == (False, "action 4 is not one of 0..3")
    assert helper.answer(qs["id"], 3) == (True, "ok")
    th.join(5)
    assert result == {"a": 3}


def test_step_records_and_the_log_carry_another_tasks_options(tmp_path):
    rec = StepRecord(0, [0.5, 0.3, 0.2], [0, 1], "help", 1, 1, options=("a", "b", "c"))
    d = rec.to_dict()
    assert d["options"] == ["a", "b", "c"] and rec.describe().startswith("t=0   C(t)={0:a 0.50, 1:b 0.30}")
    six = StepRecord(0, [1 / 6] * 6, [2], "auto", 2)
    assert "options" not in six.to_dict() and six.describe().endswith("auto -> go forward")
    ep = episode_from_dict(
        {
            "env_id": "k",
            "seed": None,
            "mission": "",
            "family": None,
            "outcome": "success",
            "steps": [d, six.to_dict()],
        }
    )
    assert ep.steps[0].options == ("a", "b", "c") and ep.steps[1] == six
    with InterventionLog(tmp_path / "log.jsonl") as log:
        assert LoggingHelper(OracleHelper(), log, "r", "oracle").ask(_request(4, (0, 3), 3)) == 3
    (line,) = read_log(tmp_path / "log.jsonl")
    assert line["options"] == ["shelf 0", "shelf 1", "shelf 2", "shelf 3"] and line["choice"] == 3
    assert line["probs"] == [0.25, 0.25, 0.25, 0.25] and line["prediction_set"] == [0, 3]


def test_the_task_docstring_example_runs():
    assert doctest.testmod(cofine.planner.task, raise_on_error=False).failed == 0


def test_the_helper_pages_task_example_runs(tmp_path, monkeypatch):
    """docs/helper.md's "Your own task" block, with the oracle answering instead of the terminal."""
    import json
    from pathlib import Path

    page = (Path(__file__).parents[2] / "docs" / "helper.md").read_text(encoding="utf-8")
    code = page.split("## Your own task (Python)")[1].split("```python\n")[1].split("```")[0]
    assert "TerminalHelper())" in code
    calib = {
        "kind": "cofine-calibration",
        "schema": 1,
        "alpha": 0.05,
        "delta": 0.0,
        "qhat": 1.0,
        "k": 20,
        "n": 19,
    }
    (tmp_path / "calib.json").write_text(json.dumps(calib))
    monkeypatch.chdir(tmp_path)
    printed = []
    run = compile(code.replace("TerminalHelper())", "OracleHelper())"), "helper.md", "exec")
    exec(run, {"print": lambda *a: printed.append(a)})
    assert printed == [("success", 2, [[0, 1], list(range(17))])]  # δ = 0: every option of each step
