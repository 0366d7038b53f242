"""Test support: `cofine plan --web` in a subprocess (tiny model), its URL, and small HTTP helpers."""

from __future__ import annotations

import json
import os
import queue
import re
import subprocess
import sys
import threading
import time
import urllib.error
import urllib.request
from pathlib import Path

import gymnasium

import cofine.envs  # noqa: F401  (registers the ids)
from cofine.envs.expert import expert_actions

GOTO = "cofine/BabyAI-GoTo-v0"


def make_tiny_calibration(tmp_path: Path, make_scores, n: int = 10, sharp: float = 3.0) -> Path:
    """A CALIB.json for the tiny model from ``n`` synthetic scenarios at 1-alpha = 0.95.

    n = 10 (k > D): δ = 0, every set is full. n = 40, sharp = -1: δ ≈ 0.007, so on the GoTo seeds 34 and
    41 the tiny model's sets are {0, 1, 2, 3, 4}: "toggle" (g ≈ 0.001) is outside.
    """
    from cofine.cli.main import main

    scores = make_scores(tmp_path / "cal.jsonl", n, model="tiny:0", sharp=sharp)
    out = tmp_path / "calib.json"
    assert main(["calibrate", str(scores), "--alpha", "0.05", "--out", str(out)]) == 0
    return out


def expert_plan(env_id: str, seed: int) -> list[int]:
    """The BabyAIBot plan of a scenario: the expert's action at each step when it is followed."""
    return expert_actions(gymnasium.make(env_id), seed, 64)


class PlanProcess:
    """`cofine plan ... --web` running in a subprocess; stdout lines are collected by a thread."""

    def __init__(self, argv: list[str], cwd: Path):
        env = {**os.environ, "OMP_NUM_THREADS": "1", "PYTHONUNBUFFERED": "1"}
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "cofine.cli.main", *argv],
            cwd=cwd,
            env=env,
            stdin=subprocess.DEVNULL,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        self.lines: queue.Queue[str] = queue.Queue()
        self.out: list[str] = []
        self.pump = threading.Thread(target=self._pump, daemon=True)
        self.pump.start()

    def _pump(self) -> None:
        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            self.lines.put(line)

    def wait_for(self, pattern: str, timeout: float = 300) -> re.Match:
        deadline = time.monotonic() + timeout
        while True:
            left = deadline - time.monotonic()
            if left <= 0 or self.proc.poll() is not None and self.lines.empty():
                err = self.proc.stderr.read() if self.proc.poll() is not None else ""
                raise AssertionError(
                    f"no line matching {pattern!r}; stdout so far:\n{''.join(self.out)}\n{err}"
                )
            try:
                line = self.lines.get(timeout=min(left, 0.5))
            except queue.Empty:
                continue
            self.out.append(line)
            m = re.search(pattern, line)
            if m:
                return m

    def url(self) -> str:
        self.wait_for(r"open this page to help the robot")
        return self.wait_for(r"(http://\S+)").group(1)

    def finish(self, timeout: float = 60) -> tuple[int, str, str]:
        """Wait for the exit; (returncode, all stdout, stderr)."""
        rc = self.proc.wait(timeout)
        self.pump.join(timeout)  # every line read: the pump ends at the end of stdout
        while not self.lines.empty():
            self.out.append(self.lines.get())
        return rc, "".join(self.out), self.proc.stderr.read()

    def kill(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait(10)


def http(url: str, body: dict | None = None) -> tuple[int, dict | str]:
    data = json.dumps(body).encode() if body is not None else None
    try:
        with urllib.request.urlopen(urllib.request.Request(url, data=data), timeout=10) as r:
            raw, status = r.read(), r.status
    except urllib.error.HTTPError as e:
        raw, status = e.read(), e.code
    try:
        return status, json.loads(raw)
    except ValueError:
        return status, raw.decode(errors="replace")


def api(url: str, path: str) -> str:
    """The URL of ``path`` on the server of ``url`` (the printed page URL), with its token."""
    base, token = url.split("/?token=")
    return f"{base}{path}?token={token}"


def wait_question(url: str, after: int = 0, timeout: float = 60) -> dict:
    """The state once a question with id > ``after`` is open."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        status, state = http(api(url, "/api/state"))
        assert status == 200, state
        if state["status"] == "asking" and state["question"]["id"] > after:
            return state
        time.sleep(0.1)
    raise AssertionError(f"no question after {after} within {timeout} s; last state {state}")
