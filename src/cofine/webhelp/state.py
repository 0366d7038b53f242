"""The web helper's state, shared by the planner thread (which asks) and the server thread (which answers).

:class:`WebHelper` is a :class:`cofine.planner.helpers.Helper`: ``ask`` publishes the question (scene,
frame, the step's labelled options with C(t)) and blocks until the page answers it. Every question has an
id; an answer names the id it answers, so a double click or an answer to a question already answered (a
stale tab) is refused, never applied twice. The page polls :meth:`WebHelper.poll` about once a second.

A question stays open until it is answered: a page that is closed (a tab, a link preview, a one-shot
screenshot) leaves it open, and any page opened on the same URL shows it again. It is abandoned only by
a timeout, when no page has polled for ``abandon_after`` seconds since it was asked (counted once some
page has been seen; after a timeout the next question waits for a page again), which raises
:class:`HelpAbandoned` with reason "timeout", or when the run is stopped (Ctrl-C: the interventions log
records reason "stopped").
"""

from __future__ import annotations

import io
import threading
import time
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from cofine.planner.helpers import HelpAbandoned, HelpRequest
from cofine.planner.loop import Episode

WAIT_TICK_S = 0.25  # how often a blocked ask() re-checks the heartbeat


def png_bytes(frame: np.ndarray) -> bytes:
    """An RGB frame (H, W, 3) as PNG bytes, in memory."""
    from PIL import Image

    buf = io.BytesIO()
    Image.fromarray(np.asarray(frame, dtype=np.uint8)).save(buf, format="PNG")
    return buf.getvalue()


class WebHelper:
    """Helper answered from the web page; thread-safe. ``n_episodes`` drives the progress indicator."""

    def __init__(
        self,
        n_episodes: int,
        abandon_after: float = 600.0,
        clock: Callable[[], float] = time.monotonic,
        scenarios: Sequence[tuple[str | None, int | None]] | None = None,
    ):
        self.n_episodes = n_episodes
        self.abandon_after, self.clock = abandon_after, clock
        # the run's (env_id, seed) pairs in order: a question names its episode k of n, also on resume
        self.scenarios = list(scenarios) if scenarios is not None else None
        self._k: int | None = None  # the current episode, 1-based, where the scenarios tell it
        self._abandoned: str | None = None  # why the current episode's question was abandoned
        self._cond = threading.Condition()
        self._status = "starting"  # starting | acting | asking | finished
        self._question: dict[str, Any] | None = None
        self._frame: bytes | None = None
        self._qid = 0
        self._answer: tuple[int, int | None] | None = None  # (question id, action or None = halt)
        self._shown_at: float | None = None
        self._asked_at = 0.0
        self._last_seen: float | None = None
        self._episodes: list[dict] = []
        self._summary: dict | None = None
        self._step: int | None = None
        self._final_seen = False
        self.last_response_s: float | None = None
        self.last_abandoned: str | None = None  # why the last abandoned question was abandoned

    # ---- planner side -------------------------------------------------------------------------

    def ask(self, request: HelpRequest) -> int | None:
        """Publish ``request`` and wait for the page's answer; HelpAbandoned ("timeout") when no page has
        polled for ``abandon_after`` s since the question was asked."""
        frame = request.scene.frame() if request.scene is not None else None
        pair = (request.env_id, request.seed)
        with self._cond:
            if self.scenarios and pair in self.scenarios:
                self._k = self.scenarios.index(pair) + 1
            self._qid += 1
            qid = self._qid
            self._question = self._payload(qid, request)
            self._frame = png_bytes(frame) if frame is not None else None
            self._answer, self._shown_at, self._status = None, None, "asking"
            self._asked_at = self.clock()
            self._cond.notify_all()
            try:
                while self._answer is None:
                    if self._timed_out():
                        self._last_seen = None  # the next question waits for a page to come back
                        self._abandoned = self.last_abandoned = "timeout"
                        raise HelpAbandoned(
                            f"no page watched step {request.t + 1} for {self.abandon_after:g} s", reason="timeout"
                        )
                    self._cond.wait(WAIT_TICK_S)
                _, action = self._answer
                shown = self._shown_at if self._shown_at is not None else self.clock()
                self.last_response_s = max(0.0, self.clock() - shown)
                return action
            finally:
                self._status, self._question = "acting", None

    def _timed_out(self) -> bool:
        """No page has polled for ``abandon_after`` s since the question was asked (once one was seen)."""
        if self._last_seen is None:
            return False  # no page yet (or none since the last timeout): wait for one
        return self.clock() - max(self._last_seen, self._asked_at) > self.abandon_after

    def _payload(self, qid: int, req: HelpRequest) -> dict[str, Any]:
        scene = req.scene
        labels = req.labels
        options = [
            {
                "action": a,
                "label": labels[a],
                "name": req.options[a],
                "confidence": float(req.probs[a]),
                "in_set": a in req.candidates,
            }
            for a in range(req.k)
        ]
        options.sort(key=lambda o: (not o["in_set"], -o["confidence"] if o["in_set"] else o["action"]))
        return {
            "id": qid,
            "step": req.t + 1,
            "mission": req.mission,
            "env_id": req.env_id,
            "seed": req.seed,
            "history": list(req.history_names),
            # a task with neither a scene nor a mission line: the person reads what the LLM read
            "prompt": req.prompt if scene is None and not req.mission and req.prompt else None,
            "options": options,
            "carrying": scene.carrying if scene else None,
            "position": list(scene.position) if scene else None,
            "heading": scene.heading_name if scene else None,
            # the grid with its column and row numbers, as at the terminal (the caption names them)
            "grid": "\n".join(scene.text().splitlines()[: len(scene.grid) + 1]) if scene else None,
            "legend": list(scene.legend) if scene else [],
            "has_frame": req.scene is not None,
        }

    def on_step(self, t: int) -> None:
        """The robot decided step ``t`` (0-based) on its own or after help."""
        with self._cond:
            self._status, self._step = "acting", t + 1

    def episode_done(self, ep: Episode) -> None:
        with self._cond:
            outcome = ep.outcome
            if outcome == "abandoned" and self._abandoned:
                outcome = f"abandoned ({self._abandoned})"
            self._episodes.append(
                {
                    "seed": ep.seed,
                    "env_id": ep.env_id,
                    "mission": ep.mission,
                    "outcome": outcome,
                    "success": ep.success,
                    "steps": len(ep.steps),
                    "help": sum(len(s.prediction_set) > 1 for s in ep.steps),
                }
            )
            self._step, self._abandoned = None, None
            if self.scenarios and (ep.env_id, ep.seed) in self.scenarios:
                self._k = self.scenarios.index((ep.env_id, ep.seed)) + 2

    def finish(self, summary: dict) -> None:
        """The run is over: the page shows ``summary`` (from cofine.planner.summarize)."""
        with self._cond:
            self._status, self._summary = "finished", summary
            self._cond.notify_all()

    def wait_until_seen_finished(self, timeout: float) -> bool:
        """Wait (≤ ``timeout`` s) until a page has polled after :meth:`finish`, so it shows the summary."""
        deadline = self.clock() + timeout
        with self._cond:
            while not self._final_seen:
                left = deadline - self.clock()
                if left <= 0:
                    return False
                self._cond.wait(min(left, WAIT_TICK_S))
        return True

    # ---- server side --------------------------------------------------------------------------

    def poll(self) -> dict[str, Any]:
        """The page's view of the run (the heartbeat: every call marks the page as present)."""
        with self._cond:
            now = self.clock()
            self._last_seen = now
            if self._status == "asking" and self._shown_at is None:
                self._shown_at = now
            if self._status == "finished":
                self._final_seen = True
                self._cond.notify_all()
            done = len(self._episodes) if self._k is None else self._k - 1  # a resumed run counts all
            return {
                "status": self._status,
                "episode": min(done + 1, self.n_episodes),
                "n_episodes": self.n_episodes,
                "episodes_done": min(done, self.n_episodes),
                "step": self._step,
                "question": self._question,
                "episodes": list(self._episodes),
                "summary": self._summary,
            }

    def frame(self, qid: int) -> bytes | None:
        """PNG of question ``qid``'s frame, or None if that question is not the open one."""
        with self._cond:
            if self._question is None or self._question["id"] != qid:
                return None
            return self._frame

    def answer(self, qid: int, action: int | None) -> tuple[bool, str]:
        """Apply the page's answer to question ``qid``; (False, why) for a stale or repeated answer, or
        an option index the open question does not have."""
        with self._cond:
            k = len(self._question["options"]) if self._question is not None else None
            if action is not None and k is not None and not 0 <= action < k:
                return False, f"action {action} is not one of 0..{k - 1}"
            self._last_seen = self.clock()
            if self._question is None or self._question["id"] != qid:
                return False, f"question {qid} is not open (already answered or stale)"
            if self._answer is not None:
                return False, f"question {qid} was already answered"
            self._answer = (qid, action)
            self._cond.notify_all()
            return True, "ok"
