"""The web helper end to end in a real headless browser: Debian's Chromium driven by Playwright.

`cofine plan --web` (tiny model, δ ≈ 0.007: every step asks, C(t) = all but "toggle") serves three
episodes on a free loopback port, with --abandon-after 15:

1. the first page is closed at the first question (as a link preview or a one-shot screenshot does);
   a page opened later on the same URL gets the same question, and answers the episode with number keys;
2. that page is closed at episode 2's first question and none comes back: after 15 s the episode is
   abandoned, by timeout, and the server goes on;
3. a third page answers episode 3 by clicks (one double click, once "toggle", outside the set).

The test checks the frame, the numbered grid, the readable confidence bars, the set, the final page (no
stale scene, the answers' summary with the outside-the-set share), the log and that a request without
the token is refused, and saves screenshots into its tmp_path.
"""

from __future__ import annotations

import json
import re
import shutil
import socket
import time
from pathlib import Path

import pytest
from web_run import GOTO, PlanProcess, expert_plan, make_tiny_calibration

CHROMIUM = shutil.which("chromium") or ("/usr/bin/chromium" if Path("/usr/bin/chromium").exists() else None)
FLAGS = [
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
]
SEEDS = (34, 55, 41)  # GoTo scenarios whose expert plans are 2 steps long
TOGGLE = 5  # outside the tiny model's sets with the calibration below

pytestmark = [
    pytest.mark.slow,
    pytest.mark.skipif(
        CHROMIUM is None,
        reason="needs Debian's chromium (apt-get install chromium); scripts/test.sh installs it",
    ),
]


def until(condition, timeout: float = 30.0) -> None:
    deadline = time.monotonic() + timeout
    while not condition():
        assert time.monotonic() < deadline, "timed out"
        time.sleep(0.1)


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_web_helper_in_chromium(tmp_path, make_scores):
    sync_api = pytest.importorskip(
        "playwright.sync_api", reason="needs the playwright package (the dev extra)"
    )
    expect = sync_api.expect
    calib = make_tiny_calibration(tmp_path, make_scores, n=40, sharp=-1.0)
    dataset = tmp_path / "scenarios.jsonl"
    dataset.write_text(
        "".join(json.dumps({"id": f"web-{s}", "env_id": GOTO, "seed": s}) + "\n" for s in SEEDS)
    )
    out, log = tmp_path / "run" / "plan.json", tmp_path / "run" / "interventions.jsonl"
    port = free_port()
    argv = [
        "plan",
        "--calibration",
        str(calib),
        "--model",
        "tiny",
        "--dataset",
        str(dataset),
        "--out",
        str(out),
    ]
    argv += ["--web", "--port", str(port), "--abandon-after", "15", "--interventions", str(log)]
    proc = PlanProcess(argv, cwd=tmp_path)
    keyed, plan = expert_plan(GOTO, SEEDS[0]), expert_plan(GOTO, SEEDS[2])

    def question(page, episode: int, t: int) -> None:
        # Playwright's string predicates need eval, which the page's CSP forbids: use locators
        expect(page.locator("#where")).to_have_text(re.compile(f"^step {t + 1} "), timeout=120_000)
        expect(page.locator("#question")).to_be_visible()
        expect(page.locator("#progress-text")).to_have_text(f"episode {episode} of {len(SEEDS)}")
        assert f"actions so far ({t})" in page.inner_text("#history")

    try:
        url = proc.url()
        assert url.startswith(f"http://127.0.0.1:{port}/?token=")
        with sync_api.sync_playwright() as pw:
            browser = pw.chromium.launch(executable_path=CHROMIUM, args=FLAGS)
            context = browser.new_context(viewport={"width": 1180, "height": 760})
            # episode 1: a page shows the first question and is closed (a preview, a screenshot) ...
            page = context.new_page()
            page.goto(url)
            question(page, 1, 0)
            state_url = url.replace("/?token=", "/api/state?token=")
            first_id = context.request.get(state_url).json()["question"]["id"]
            page.close()
            time.sleep(4)  # longer than the 3 s after which a closed page used to abandon the episode
            # ... and the question is still open for a page opened later on the same URL
            page = context.new_page()
            page.goto(url)
            question(page, 1, 0)
            assert context.request.get(state_url).json()["question"]["id"] == first_id
            assert "press an option's number (0-5)" in page.inner_text("#keys")
            # number keys answer, as in annotation tools; a second press before the next question is a no-op
            for t, action in enumerate(keyed):
                question(page, 1, t)
                page.keyboard.press(str(action))
                if t == 0:
                    page.keyboard.press(str(action))
            # episode 2: its page is closed and none comes back: abandoned after --abandon-after 15 s
            question(page, 2, 0)
            page.close()
            proc.wait_for(r"seed 55 GoTo: abandoned \(timeout: no page watched the question for 15 s\)", timeout=90)

            # a request without the token (or with a wrong one) is refused
            base = url.split("/?token=")[0]
            assert context.request.get(f"{base}/api/state").status == 403
            assert context.request.get(f"{base}/?token=nope").status == 403
            refused = context.new_page()
            refused.goto(f"{base}/")
            assert "403 forbidden" in refused.inner_text("body")
            refused.close()

            # episode 3, on a new page: the expert's action at every question until the mission is done
            page = context.new_page()
            page.goto(url)
            shots, missions = [], []
            # the expert's action at each question, and once "toggle", outside C(t): at step 2 the robot
            # faces an empty cell, so it is a no-op and the expert's plan goes on unchanged after it
            clicks = [plan[0], TOGGLE, *plan[1:]]
            for t, action in enumerate(clicks):
                question(page, 3, t)
                until(lambda: page.eval_on_selector("#frame", "img => img.complete && img.naturalWidth > 0"))
                size = page.eval_on_selector("#frame", "img => [img.naturalWidth, img.naturalHeight]")
                assert size == [256, 256]
                members = page.eval_on_selector_all("#members button", "bs => bs.map(b => +b.dataset.action)")
                assert sorted(members) == [0, 1, 2, 3, 4] and page.locator("#members .in-set").count() == 5
                assert not page.locator(f'button[data-action="{TOGGLE}"]').is_visible()  # one click away
                texts = page.eval_on_selector_all("#members button", "bs => bs.map(b => b.textContent)")
                assert all(re.search(r"^\u2605 \d[a-z ]+\d\.\d\d$", x) for x in texts), texts  # "★ 2go forward0.17"
                # the bars: a 160 px track for g from 0 to 1, filled to g (not a sliver of at most 25 px)
                bars = page.eval_on_selector_all(
                    "#members button",
                    "bs => bs.map(b => [b.querySelector('.track').getBoundingClientRect().width, "
                    "b.querySelector('.bar').getBoundingClientRect().width, +b.textContent.slice(-4)])",
                )
                assert all(track >= 150 and abs(fill - g * track) <= 0.01 * track + 1 for track, fill, g in bars), bars
                # the text grid with column and row numbers, as the caption names a column and a row
                grid = page.inner_text("#grid").splitlines()
                assert grid[0].split() == [str(x) for x in range(8)] and grid[1].split()[:2] == ["0", "#"]
                assert [row.split()[0] for row in grid[1:]] == [str(y) for y in range(8)]
                missions.append(page.inner_text("#mission"))
                shots.append(tmp_path / f"helper-web-step{t + 1}.png")
                if action == TOGGLE:
                    page.click("#others-box summary")  # "other actions (outside the set)"
                    page.screenshot(path=str(shots[-1]), full_page=True)
                    page.locator(f'#others button[data-action="{TOGGLE}"]').click()
                    continue
                page.screenshot(path=str(shots[-1]), full_page=True)
                button = page.locator(f'#members button[data-action="{action}"]')
                button.dblclick() if t == 0 else button.click()  # a double click is applied once
            page.wait_for_selector("#summary:not([hidden])", timeout=60_000)
            summary = page.inner_text("#summary")
            assert "Run summary" in summary and "episodes: 3, success 66.7%" in summary
            assert "abandoned 1" in summary and "success 2" in summary
            # the final page: the last question's scene is gone; the answers' summary the terminal prints
            assert not page.locator("#scene").is_visible() and not page.locator("#frame").is_visible()
            answers = page.inner_text("#answers")
            assert "outside the set: 20.0% of choices (1)" in answers and "agreement with the expert: 80.0%" in answers
            assert "answers: 6 (5 chosen, 0 halted, 1 abandoned: timeout 1)" in answers
            rows = page.eval_on_selector_all(
                "#episodes tbody tr", "rs => rs.map(r => r.children[2].textContent)"
            )
            assert rows == ["success", "abandoned (timeout)", "success"]
            page.screenshot(path=str(tmp_path / "helper-web-summary.png"), full_page=True)
            browser.close()
        rc, stdout, stderr = proc.finish(timeout=60)
    finally:
        proc.kill()
    assert rc == 0, (stdout, stderr)
    assert "closed loop over 3 episode(s): success 66.7%" in stdout
    assert "outside the set: 20.0% of choices (1)" in stdout and "agreement with the expert: 80.0%" in stdout
    assert all(s.stat().st_size > 10_000 for s in shots)
    lines = [json.loads(x) for x in log.read_text().splitlines()]
    answers = [x for x in lines if x["kind"] == "cofine-intervention"]
    episodes = [x for x in lines if x["kind"] == "cofine-episode"]
    assert [(x["scenario"], x["outcome"]) for x in episodes] == [
        ("web-34", "success"),
        ("web-55", "abandoned"),
        ("web-41", "success"),
    ]
    # one line per question: the closed page did not abandon episode 1, the second key press and the
    # double click were not applied twice; the abandoned question says why
    assert [(x["scenario"], x["outcome"], x["step"], x.get("reason")) for x in answers] == [
        ("web-34", "chose", t, None) for t in range(len(keyed))
    ] + [("web-55", "abandoned", 0, "timeout")] + [("web-41", "chose", t, None) for t in range(len(clicks))]
    assert [x["choice"] for x in answers[: len(keyed)]] == keyed
    chosen = answers[len(keyed) + 1 :]
    assert [x["choice"] for x in chosen] == clicks and [x["expert_action"] for x in chosen] == plan[:1] + plan
    assert (
        [x["in_set"] for x in chosen]
        == [x["agrees_with_expert"] for x in chosen]
        == [True, False] + [True] * (len(plan) - 1)
    )
    assert all(x["source"] == "web" and x["response_s"] >= 0 and x["seed"] == SEEDS[2] for x in chosen)
    result = json.loads(out.read_text())
    assert [e["outcome"] for e in result["episodes"]] == ["success", "abandoned", "success"]
    assert result["interventions"] == str(log)
    assert set(missions) == {result["episodes"][2]["mission"]}


def test_letter_keys_answer_a_step_labelled_a_to_z(tmp_path):
    """A task of 12 options (labels A-L) without a scene, on the page in Chromium: a lower-case letter
    key chooses its option; the page shows the prompt instead of a scene."""
    import threading

    import numpy as np

    from cofine.planner import HelpRequest
    from cofine.webhelp import WebHelper, WebServer, bind_socket

    sync_api = pytest.importorskip("playwright.sync_api", reason="needs the playwright package (the dev extra)")
    options = tuple(f"shelf {i}" for i in range(12))
    probs = np.full(12, 0.02)
    probs[[0, 4, 11]] = [0.3, 0.25, 0.25]
    req = HelpRequest(0, "", (0, 4, 11), probs, options=options, prompt="Which shelf holds the cups?\nA. shelf 0")
    helper, result = WebHelper(1), {}
    with WebServer(helper, bind_socket("127.0.0.1", 0)) as server:
        th = threading.Thread(target=lambda: result.update(answer=helper.ask(req)), daemon=True)
        th.start()
        with sync_api.sync_playwright() as pw:
            browser = pw.chromium.launch(executable_path=CHROMIUM, args=FLAGS)
            page = browser.new_page(viewport={"width": 1180, "height": 760})
            page.goto(server.url)
            sync_api.expect(page.locator("#question")).to_be_visible(timeout=30_000)
            assert "press an option's letter (A-L)" in page.inner_text("#keys")
            assert page.inner_text("#prompt").startswith("Which shelf holds the cups?")
            assert not page.locator("#scene").is_visible() and page.inner_text("#where") == "step 1"
            keys = page.eval_on_selector_all("#members .key", "ks => ks.map(k => k.textContent)")
            assert keys == ["A", "E", "L"]
            page.screenshot(path=str(tmp_path / "letters.png"), full_page=True)
            page.keyboard.press("x")  # no option X: nothing happens
            page.keyboard.press("l")  # either case: option L, the twelfth
            th.join(30)
            browser.close()
    assert result == {"answer": 11}
