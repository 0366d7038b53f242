"""The web helper answers one TextWorld question in Chromium: the page shows the game's prompt and the step's
commands as options; the key of the expert's command carries it out in the game."""

from __future__ import annotations

import shutil
import threading
from pathlib import Path

import numpy as np
import pytest

CHROMIUM = shutil.which("chromium") or ("/usr/bin/chromium" if Path("/usr/bin/chromium").exists() else None)
FLAGS = ["--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run", "--disable-background-networking",
         "--disable-component-update", "--disable-sync"]

pytestmark = [
    pytest.mark.slow,
    pytest.mark.skipif(CHROMIUM is None, reason="needs Debian's chromium (apt-get install chromium)"),
]


def test_web_helper_answers_a_textworld_question(tmp_path):
    pytest.importorskip("textworld")
    sync_api = pytest.importorskip("playwright.sync_api", reason="needs the playwright package (the dev extra)")
    from cofine.labels import labels_for
    from cofine.planner import run_task
    from cofine.textworld import GameSpec, TextWorldTask
    from cofine.webhelp import WebHelper, WebServer, bind_socket

    task = TextWorldTask(GameSpec("treasure", ("--level", "3"), 11), cache=tmp_path / "games")
    task.reset()
    options, expert = task.options, task.expert()
    prompt, objective = task.prompt, task.objective
    assert prompt.startswith("Select a command") and objective in prompt

    def uniform(prompts, num_options):  # every option in C(t): the helper is asked
        return np.array([[1.0 / k] * k + [np.nan] * (max(num_options) - k) for k in num_options])

    helper, result = WebHelper(1), {}
    with WebServer(helper, bind_socket("127.0.0.1", 0)) as server:
        run = threading.Thread(target=lambda: result.update(
            ep=run_task(task, uniform, 0.0, helper, max_steps=1, reset=False)), daemon=True)
        run.start()
        with sync_api.sync_playwright() as pw:
            browser = pw.chromium.launch(executable_path=CHROMIUM, args=FLAGS)
            page = browser.new_page(viewport={"width": 1180, "height": 900})
            page.goto(server.url)
            sync_api.expect(page.locator("#question")).to_be_visible(timeout=30_000)
            shown = page.inner_text("#prompt")
            assert shown.startswith("Select a command") and "Goal of the agent:" in shown
            keys = page.eval_on_selector_all("#members .key", "ks => ks.map(k => k.textContent)")
            assert keys == list(labels_for(len(options)))
            body = page.inner_text("body")
            assert all(cmd in body for cmd in options) and objective[:40] in shown
            page.keyboard.press(labels_for(len(options))[expert].lower())
            run.join(60)
            browser.close()
    ep = result["ep"]
    assert ep.steps[0].decision == "help" and ep.steps[0].action == expert
    assert task.commands == [options[expert]]
