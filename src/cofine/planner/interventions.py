"""Interventions are data: every answer of a human helper, appended to a JSON Lines log, and its summary.

Each line is written with one ``os.write`` on an ``O_APPEND`` descriptor and fsynced, so a line is
either in the file whole or not at all, and lines of several writers never interleave. The format is in
docs/contracts.md ("Interventions log"). :class:`LoggingHelper` wraps any helper (terminal, web, oracle)
and logs each answer; :func:`summarize_log` computes help rate, outside-set choices and agreement with
the expert from the log alone.
"""

from __future__ import annotations

import os
import secrets
import statistics
import time
from collections import Counter
from collections.abc import Mapping, Sequence
from datetime import UTC, datetime
from pathlib import Path

from cofine.actions import ACTIONS
from cofine.errors import CofineError
from cofine.io import JSONRefused, check_not_special, open_regular, parse_json, to_json
from cofine.planner.helpers import HelpAbandoned, Helper, HelpRequest
from cofine.planner.loop import Episode

KIND_ANSWER = "cofine-intervention"
KIND_EPISODE = "cofine-episode"
SCHEMA = 1


def new_run_id() -> str:
    """A run id for the log: UTC time plus a random suffix (sorts by time, never collides)."""
    return datetime.now(UTC).strftime("%Y%m%dT%H%M%SZ-") + secrets.token_hex(3)


def _check_existing(path: Path) -> None:
    """An existing log must be ours and end with a whole line, else appending would corrupt it."""
    check_not_special(path, "--interventions")  # a FIFO there would block the open forever
    if not path.exists() or path.stat().st_size == 0:
        return
    if not path.is_file():
        raise CofineError(f"interventions log {path} is not a file; choose another --interventions path")
    with path.open("rb") as f:
        first = f.readline()
        f.seek(-1, os.SEEK_END)
        last_byte = f.read(1)
    try:
        kind = parse_json(first.decode("utf-8"), f"{path}:1", "choose another --interventions path", jsonl=True).get("kind")
    except (CofineError, AttributeError, UnicodeDecodeError):
        kind = None
    if kind not in (KIND_ANSWER, KIND_EPISODE):
        raise CofineError(f"{path} is not a cofine interventions log; choose another --interventions path")
    if last_byte != b"\n":
        raise CofineError(
            f"interventions log {path} ends with a torn line; remove its last line or choose another --interventions path"
        )


class InterventionLog:
    """Append-only JSON Lines log; :meth:`append` writes one whole line atomically and fsyncs it."""

    def __init__(self, path: str | Path):
        self.path = Path(path)
        _check_existing(self.path)
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self._fd: int | None = open_regular(self.path, os.O_WRONLY | os.O_APPEND | os.O_CREAT, "interventions log",
                                                "choose another --interventions path")
        except OSError as e:
            raise CofineError(
                f"cannot write interventions log {self.path}: {e.strerror}; choose a writable --interventions path"
            ) from None
        self.n_lines = 0

    def append(self, record: Mapping) -> None:
        """Write ``record`` as one line: a single os.write of the whole line, then fsync."""
        if self._fd is None:
            raise RuntimeError(f"interventions log {self.path} is closed")
        data = (to_json(record, self.path, separators=(",", ":")) + "\n").encode("utf-8")
        written = os.write(self._fd, data)
        if written != len(data):  # only a full disk does this; the reader drops the torn line
            raise CofineError(
                f"short write to {self.path} ({written} of {len(data)} bytes); is the disk full?"
            )
        os.fsync(self._fd)
        self.n_lines += 1

    def close(self) -> None:
        if self._fd is not None:
            os.close(self._fd)
            self._fd = None

    def __enter__(self) -> InterventionLog:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


class LoggingHelper:
    """Wraps a helper; logs every answer (or halt, or abandonment) with its response time.

    ``source`` is "terminal", "web" or "oracle"; ``ids`` maps (env_id, seed) to a scenario id (default
    ``"<env_id>:<seed>"``). The response time is the inner helper's ``last_response_s`` when it measures
    one (the web helper: from when the page showed the question), else the time ``ask`` took.
    """

    def __init__(
        self,
        helper: Helper,
        log: InterventionLog,
        run_id: str,
        source: str,
        ids: Mapping[tuple[str, int], str] | None = None,
    ):
        self.helper, self.log, self.run_id, self.source = helper, log, run_id, source
        self.ids = dict(ids or {})

    def scenario_id(self, env_id: str | None, seed: int | None) -> str:
        return self.ids.get((env_id, seed)) or f"{env_id}:{seed}"  # type: ignore[arg-type]

    def ask(self, request: HelpRequest) -> int | None:
        setattr(self.helper, "last_response_s", None)  # noqa: B010 - helpers may not define it
        start = time.monotonic()
        try:
            answer = self.helper.ask(request)
        except HelpAbandoned as e:
            self._write(request, None, "abandoned", time.monotonic() - start, e.reason)
            raise
        except KeyboardInterrupt:  # Ctrl-C while the question was open: on disk before the run ends
            self._write(request, None, "abandoned", time.monotonic() - start, "stopped")
            raise
        outcome = "halted" if answer is None else "chose"
        self._write(request, answer, outcome, time.monotonic() - start)
        return answer

    def _write(
        self, req: HelpRequest, answer: int | None, outcome: str, elapsed: float, reason: str | None = None
    ) -> None:
        measured = getattr(self.helper, "last_response_s", None)
        cset = [int(a) for a in req.candidates]
        record = {
            "kind": KIND_ANSWER,
            "schema": SCHEMA,
            "run": self.run_id,
            "source": self.source,
            "time": datetime.now(UTC).isoformat(timespec="milliseconds"),
            "scenario": self.scenario_id(req.env_id, req.seed),
            "env_id": req.env_id,
            "seed": req.seed,
            "step": req.t,
            "mission": req.mission,
            "probs": [round(float(p), 6) for p in req.probs],
            "prediction_set": cset,
            "outcome": outcome,
            "choice": None if answer is None else int(answer),
            "in_set": None if answer is None else int(answer) in cset,
            "expert_action": req.expert_action,
            "agrees_with_expert": None
            if answer is None or req.expert_action is None
            else int(answer) == req.expert_action,
            "response_s": round(float(measured if measured is not None else elapsed), 3),
        }
        if outcome == "abandoned":  # why nobody answered: "timeout" or "stopped" (the run was stopped)
            record["reason"] = reason
        if tuple(req.options) != ACTIONS:  # another task's options: the indices above refer to them
            record["options"] = list(req.options)
        self.log.append(record)

    def episode_done(self, ep: Episode, scenario_id: str | None = None) -> None:
        """One ``cofine-episode`` line: the decisions of the episode, so the help rate has a denominator."""
        self.log.append(
            {
                "kind": KIND_EPISODE,
                "schema": SCHEMA,
                "run": self.run_id,
                "source": self.source,
                "time": datetime.now(UTC).isoformat(timespec="milliseconds"),
                "scenario": scenario_id or self.scenario_id(ep.env_id, ep.seed),
                "env_id": ep.env_id,
                "seed": ep.seed,
                "outcome": ep.outcome,
                "success": ep.success,
                "n_steps": len(ep.steps),
                "n_help_requests": ep.n_help_requests,
                "n_helped": ep.n_help,
            }
        )


_LOG_FIX = "give an interventions log written by `cofine plan` (this one is not, or is damaged)"


def _int(v: object) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)


def _count(v: object) -> bool:
    return _int(v) and v >= 0  # type: ignore[operator]


def _opt(check):  # null or ``check``
    return lambda v: v is None or check(v)


# each line kind's fields that summarize_log reads: (check, what it must be); all required
_ANSWER_FIELDS = {
    "run": (lambda v: isinstance(v, str) and v != "", "a non-empty string"),
    "outcome": (lambda v: v in ("chose", "halted", "abandoned"), "chose, halted or abandoned"),
    "choice": (_opt(_count), "an option index or null"),
    "in_set": (_opt(lambda v: isinstance(v, bool)), "true, false or null"),
    "expert_action": (_opt(_count), "an option index or null"),
    "response_s": (_opt(lambda v: (_int(v) or isinstance(v, float)) and v >= 0), "seconds >= 0 or null"),
    "prediction_set": (lambda v: isinstance(v, list) and all(_count(a) for a in v), "a list of option indices"),
}
_EPISODE_FIELDS = {
    "run": _ANSWER_FIELDS["run"],
    "outcome": (lambda v: isinstance(v, str), "a string"),
    "success": (lambda v: isinstance(v, bool), "true or false"),
    "n_steps": (_count, "a count >= 0"),
    "n_help_requests": (_count, "a count >= 0"),
}


def check_log_line(rec: dict, where: str) -> dict:
    """Every field of one log line that the summary reads, with its type and range (a swapped type or a
    negative count gave a "help rate" of -500 %); a CofineError names ``where`` and the field."""
    fields = _ANSWER_FIELDS if rec["kind"] == KIND_ANSWER else _EPISODE_FIELDS
    for key, (ok, says) in fields.items():
        if key not in rec:
            raise CofineError(f"{where}: a {rec['kind']} line lacks '{key}'; {_LOG_FIX}")
        if not ok(rec[key]):
            raise CofineError(f"{where}: '{key}' must be {says}, got {rec[key]!r}; {_LOG_FIX}")
    if rec["kind"] == KIND_ANSWER:
        if (rec["outcome"] == "chose") != (rec["choice"] is not None) or (rec["choice"] is None) != (
            rec["in_set"] is None
        ):
            raise CofineError(f"{where}: outcome {rec['outcome']!r}, choice {rec['choice']!r} and in_set "
                              f"{rec['in_set']!r} disagree (a choice exactly when chosen); {_LOG_FIX}")
    else:
        helped = rec.get("n_helped", 0)  # not read by the summary, but checked where present
        if not _count(helped):
            raise CofineError(f"{where}: 'n_helped' must be a count >= 0, got {helped!r}; {_LOG_FIX}")
        if helped > rec["n_help_requests"] or rec["n_help_requests"] > rec["n_steps"]:
            raise CofineError(f"{where}: n_helped {helped!r} <= n_help_requests {rec['n_help_requests']} <= "
                              f"n_steps {rec['n_steps']} does not hold; {_LOG_FIX}")
    return rec


def read_log(path: str | Path) -> list[dict]:
    """The lines of an interventions log; a torn last line (a crash mid-write) is dropped."""
    path = Path(path)
    if not path.is_file():
        raise CofineError(f"interventions log {path} does not exist; give the --interventions file of a run")
    lines = path.read_bytes().split(b"\n")
    out: list[dict] = []
    for i, raw in enumerate(lines, 1):
        if not raw.strip():
            continue
        try:
            rec = parse_json(raw.decode("utf-8"), f"{path}:{i}", _LOG_FIX, jsonl=True)
        except JSONRefused:  # a whole line with a value no writer makes (NaN, too deep, ...): not torn
            raise
        except (CofineError, UnicodeDecodeError):
            if i == len(lines):  # the last line, without its newline: torn
                break
            raise CofineError(f"{path}:{i} is not valid JSON; {_LOG_FIX}") from None
        if not isinstance(rec, dict) or rec.get("kind") not in (KIND_ANSWER, KIND_EPISODE):
            raise CofineError(f"{path}:{i} is not an interventions log line; is {path} a cofine log?")
        out.append(check_log_line(rec, f"{path}:{i}"))
    return out


def summarize_log(records: Sequence[dict], run: str | None = None) -> dict:
    """Help rate, outside-set choices and agreement with the expert, from log lines (one run or all).

    ``help_rate`` = help requests / decisions over the episodes that finished (their episode lines);
    ``outside_set_rate`` = choices outside C(t) / choices; ``expert_agreement`` = choices equal to the
    expert's action / choices where the expert had one.
    """
    if run is not None:
        records = [r for r in records if r.get("run") == run]
        if not records:
            raise CofineError(f"the log has no lines of run {run!r}; omit --run or give a run id it holds")
    answers = [r for r in records if r["kind"] == KIND_ANSWER]
    episodes = [r for r in records if r["kind"] == KIND_EPISODE]
    chosen = [r for r in answers if r["outcome"] == "chose"]
    graded = [r for r in chosen if r.get("expert_action") is not None]
    decisions = sum(int(e["n_steps"]) for e in episodes)
    requests = sum(int(e["n_help_requests"]) for e in episodes)
    times = [float(r["response_s"]) for r in chosen if r.get("response_s") is not None]

    def rate(k: int, n: int) -> float | None:
        return k / n if n else None

    return {
        "runs": sorted({r.get("run") for r in records if r.get("run")}),
        "n_episodes": len(episodes),
        "n_decisions": decisions,
        "n_help_requests": requests,
        "help_rate": rate(requests, decisions),
        "n_answers": len(answers),
        "n_chosen": len(chosen),
        "n_halted": sum(r["outcome"] == "halted" for r in answers),
        "n_abandoned": sum(r["outcome"] == "abandoned" for r in answers),
        "abandoned_reasons": dict(
            Counter(r.get("reason") or "unknown" for r in answers if r["outcome"] == "abandoned")
        ),
        "n_outside_set": sum(not r["in_set"] for r in chosen),
        "outside_set_rate": rate(sum(not r["in_set"] for r in chosen), len(chosen)),
        "expert_agreement": rate(sum(r["choice"] == r["expert_action"] for r in graded), len(graded)),
        "median_response_s": statistics.median(times) if times else None,
        "episode_outcomes": dict(Counter(e["outcome"] for e in episodes)),
        "success_rate": rate(sum(bool(e["success"]) for e in episodes), len(episodes)),
    }


def format_summary(s: Mapping) -> str:
    """The summary as a few lines for the terminal."""

    def pct(x: float | None) -> str:
        return "n/a" if x is None else f"{100 * x:.1f}%"

    med = s["median_response_s"]
    why = ", ".join(f"{k} {v}" for k, v in sorted(s.get("abandoned_reasons", {}).items()))
    return "\n".join(
        [
            f"episodes: {s['n_episodes']} ({pct(s['success_rate'])} success; outcomes {s['episode_outcomes']})",
            f"help rate: {pct(s['help_rate'])} ({s['n_help_requests']} help requests of {s['n_decisions']} decisions)",
            f"answers: {s['n_answers']} ({s['n_chosen']} chosen, {s['n_halted']} halted, {s['n_abandoned']} abandoned"
            + (f": {why})" if why else ")"),
            f"outside the set: {pct(s['outside_set_rate'])} of choices ({s['n_outside_set']})",
            f"agreement with the expert: {pct(s['expert_agreement'])}",
            f"median response time: {'n/a' if med is None else f'{med:.2f} s'}",
        ]
    )
