"""The web helper's state, shared by the planner thread (which asks) and the server thread (which answers).

:class:`WebHelper` is a :class:`cofine.planner.helpers.Helper`: ``ask`` publishes the question (scene,
frame, the step's labelled options with C(t)) and blocks until the page answers it. Every question has an id; an answer names the id it
answers, so a double click or an answer to a question already answered (a stale tab) is refused, never
applied twice. The page polls :meth:`WebHelper.poll` about once a second; that poll is the heartbeat: if
the page that was watching goes quiet for ``abandon_after`` seconds while a question is open (or says
goodbye on ``pagehide`` and does not come back within ``leave_grace`` seconds) the question raises
:class:`HelpAbandoned`, the episode is recorded as abandoned and the next one waits for a page.
"""

from __future__ import annotations

import io
import threading
import time
from collections.abc import Callable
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
        abandon_after: float = 120.0,
        leave_grace: float = 3.0,
        clock: Callable[[], float] = time.monotonic,
    ):
        self.n_episodes = n_episodes
        self.abandon_after, self.leave_grace, self.clock = abandon_after, leave_grace, clock
        self._cond = threading.Condition()
        self._status = "starting"  # starting | acting | asking | finished
        self._question: dict[str, Any] | None = None
        self._frame: bytes | None = None
        self._qid = 0
        self._answer: tuple[int, int | None] | None = None  # (question id, action or None = halt)
        self._shown_at: float | None = None
        self._last_seen: float | None = None
        self._left_at: float | None = None
        self._episodes: list[dict] = []
        self._summary: dict | None = None
        self._step: int | None = None
        self._final_seen = False
        self.last_response_s: float | None = None

    # ---- planner side -------------------------------------------------------------------------

    def ask(self, request: HelpRequest) -> int | None:
        """Publish ``request`` and wait for the page's answer; raises HelpAbandoned if the page went away."""
        frame = request.scene.frame() if request.scene is not None else None
        with self._cond:
            self._qid += 1
            qid = self._qid
            self._question = self._payload(qid, request)
            self._frame = png_bytes(frame) if frame is not None else None
            self._answer, self._shown_at, self._status = None, None, "asking"
            self._cond.notify_all()
            try:
                while self._answer is None:
                    if self._gone():
                        self._last_seen = self._left_at = None  # the next episode waits for a new page
                        raise HelpAbandoned(f"the page went away at step {request.t + 1}")
                    self._cond.wait(WAIT_TICK_S)
                _, action = self._answer
                shown = self._shown_at if self._shown_at is not None else self.clock()
                self.last_response_s = max(0.0, self.clock() - shown)
                return action
            finally:
                self._status, self._question = "acting", None

    def _gone(self) -> bool:
        now = self.clock()
        if self._left_at is not None and now - self._left_at > self.leave_grace:
            return True
        return self._last_seen is not None and now - self._last_seen > self.abandon_after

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
            "grid": "\n".join(scene.grid) if scene else None,
            "legend": list(scene.legend) if scene else [],
            "has_frame": req.scene is not None,
        }

    def on_step(self, t: int) -> None:
        """The robot decided step ``t`` (0-based) on its own or after help."""
        with self._cond:
            self._status, self._step = "acting", t + 1

    def episode_done(self, ep: Episode) -> None:
        with self._cond:
            self._episodes.append(
                {
                    "seed": ep.seed,
                    "env_id": ep.env_id,
                    "mission": ep.mission,
                    "outcome": ep.outcome,
                    "success": ep.success,
                    "steps": len(ep.steps),
                    "help": sum(len(s.prediction_set) > 1 for s in ep.steps),
                }
            )
            self._step = None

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
            self._last_seen, self._left_at = now, None
            if self._status == "asking" and self._shown_at is None:
                self._shown_at = now
            if self._status == "finished":
                self._final_seen = True
                self._cond.notify_all()
            done = len(self._episodes)
            return {
                "status": self._status,
                "episode": min(done + 1, self.n_episodes),
                "n_episodes": self.n_episodes,
                "episodes_done": done,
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

    def leave(self) -> None:
        """The page said goodbye (pagehide): abandoned unless a page polls again within leave_grace."""
        with self._cond:
            self._left_at = self.clock()
