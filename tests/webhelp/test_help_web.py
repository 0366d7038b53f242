"""The web helper without a browser: its state machine (fake clock), the HTTP app on a real loopback
socket (token, stale and repeated answers, frames, nothing served from disk) and the socket's faults."""

from __future__ import annotations

import json
import socket
import threading
import time
import urllib.error
import urllib.request

import numpy as np
import pytest

from cofine.errors import CofineError
from cofine.planner import HelpAbandoned, HelpRequest, Scene
from cofine.planner.interventions import (
    InterventionLog,
    LoggingHelper,
    format_summary,
    read_log,
    summarize_log,
)
from cofine.webhelp import WebHelper, WebServer, bind_socket, is_loopback
from cofine.webhelp.page import PAGE

PROBS = np.array([0.4, 0.05, 0.35, 0.05, 0.05, 0.1])


class Clock:
    def __init__(self):
        self.t = 100.0

    def __call__(self):
        return self.t


def request(t=0, expert=2, frame=True):
    scene = Scene(
        mission="go to the red ball",
        position=(1, 4),
        heading=1,
        carrying=None,
        grid=("# # # ", "# v . ", "# # # "),
        legend=("A = red ball (2 ahead)",),
        frame_fn=(lambda: np.full((8, 8, 3), 200, dtype=np.uint8)) if frame else None,
    )
    return HelpRequest(
        t,
        scene.mission,
        (0, 2),
        PROBS,
        expert,
        history=(1,) * t,
        scene=scene,
        env_id="cofine/BabyAI-GoTo-v0",
        seed=55,
    )


def ask_in_thread(helper, req, web=None):
    """Run helper.ask(req) in a thread (``web``: the WebHelper inside); returns (thread, result dict)."""
    web = web or helper
    result: dict = {}

    def go():
        try:
            result["answer"] = helper.ask(req)
        except HelpAbandoned as e:
            result["error"] = e

    th = threading.Thread(target=go, daemon=True)
    th.start()
    deadline = time.monotonic() + 5
    while web.poll()["status"] != "asking" and "error" not in result:
        assert time.monotonic() < deadline, "the question was never published"
        time.sleep(0.01)
    return th, result


def test_state_answers_once_and_refuses_stale_and_repeated_answers():
    clock = Clock()
    helper = WebHelper(2, clock=clock)
    assert helper.poll()["status"] == "starting"
    th, res = ask_in_thread(helper, request())
    state = helper.poll()
    qs = state["question"]
    assert state["status"] == "asking" and state["episode"] == 1 and state["n_episodes"] == 2
    assert [o["action"] for o in qs["options"]] == [0, 2, 1, 3, 4, 5]  # members first, by confidence
    assert [o["in_set"] for o in qs["options"]] == [True, True, False, False, False, False]
    assert qs["heading"] == "south (down)" and qs["legend"] == ["A = red ball (2 ahead)"]
    assert helper.frame(qs["id"])[:8] == b"\x89PNG\r\n\x1a\n" and helper.frame(qs["id"] + 1) is None
    assert helper.answer(qs["id"] + 1, 2) == (
        False,
        f"question {qs['id'] + 1} is not open (already answered or stale)",
    )
    assert helper.answer(qs["id"], 9)[0] is False
    clock.t += 2.5
    assert helper.answer(qs["id"], 2) == (True, "ok")
    ok, why = helper.answer(qs["id"], 0)  # the double click
    assert not ok and ("already answered" in why or "not open" in why)
    th.join(5)
    assert res == {"answer": 2} and helper.last_response_s == pytest.approx(2.5)
    assert helper.answer(qs["id"], 0)[0] is False  # once consumed: stale
    assert helper.poll()["status"] == "acting"


def test_a_closed_page_leaves_the_question_open_until_a_timeout():
    clock = Clock()
    helper = WebHelper(1, abandon_after=10, clock=clock)
    th, res = ask_in_thread(helper, request())  # ask_in_thread's polls make a page "seen"
    qid = helper.poll()["question"]["id"]
    # the page is closed (a tab, a link preview, a screenshot): nothing polls for 9 s, the question waits
    clock.t += 9
    time.sleep(0.4)
    assert "error" not in res
    state = helper.poll()  # a page opened again on the same URL gets the same open question
    assert state["status"] == "asking" and state["question"]["id"] == qid
    clock.t += 9  # 9 s since that poll: still open
    time.sleep(0.4)
    assert "error" not in res and helper.answer(qid, 2) == (True, "ok")
    th.join(5)
    assert res == {"answer": 2}
    # no page for longer than abandon_after: abandoned, and the error says why (a timeout)
    th, res = ask_in_thread(helper, request(t=1))
    clock.t += 11
    th.join(5)
    error = res.get("error")
    assert isinstance(error, HelpAbandoned) and error.reason == "timeout" and "for 10 s" in str(error)
    assert helper.last_abandoned == "timeout"
    # after a timeout the next question waits for a page, however long that takes
    th, res = ask_in_thread(helper, request(t=2))  # (its polls: a page came back)
    clock.t += 5
    helper.poll()
    clock.t += 9  # counted from the last poll, not from when the question was asked
    time.sleep(0.4)
    assert "error" not in res
    helper.answer(helper.poll()["question"]["id"], None)
    th.join(5)
    assert res == {"answer": None}
    # a page that never came is waited for: the timeout counts only once a page has been seen
    helper2 = WebHelper(1, abandon_after=10, clock=clock)
    result: dict = {}
    th2 = threading.Thread(target=lambda: result.update(answer=helper2.ask(request())), daemon=True)
    th2.start()
    clock.t += 1000
    time.sleep(0.6)
    assert th2.is_alive() and result == {}
    helper2.answer(helper2.poll()["question"]["id"], 0)
    th2.join(5)
    assert result == {"answer": 0}


def test_the_log_says_why_a_question_was_abandoned(tmp_path):
    log = InterventionLog(tmp_path / "log.jsonl")

    class TimesOut:
        def ask(self, req):
            raise HelpAbandoned("no page", reason="timeout")

    class CtrlC:
        def ask(self, req):
            raise KeyboardInterrupt

    with pytest.raises(HelpAbandoned):
        LoggingHelper(TimesOut(), log, "r1", "web").ask(request())
    with pytest.raises(KeyboardInterrupt):  # the run is stopped: the open question is on disk first
        LoggingHelper(CtrlC(), log, "r1", "terminal").ask(request(t=1))
    log.close()
    lines = read_log(tmp_path / "log.jsonl")
    assert [(x["outcome"], x["reason"], x["step"]) for x in lines] == [
        ("abandoned", "timeout", 0),
        ("abandoned", "stopped", 1),
    ]
    s = summarize_log(lines)
    assert s["n_abandoned"] == 2 and s["abandoned_reasons"] == {"stopped": 1, "timeout": 1}
    assert "answers: 2 (0 chosen, 0 halted, 2 abandoned: stopped 1, timeout 1)" in format_summary(s)


def test_payload_numbers_the_grid_and_labels_the_options_and_episodes():
    scenarios = [("cofine/BabyAI-GoTo-v0", 54), ("cofine/BabyAI-GoTo-v0", 55)]
    helper = WebHelper(2, scenarios=scenarios)
    th, _ = ask_in_thread(helper, request())
    state = helper.poll()
    qs = state["question"]
    # the grid as at the terminal: a row of column numbers, each row headed by its number
    assert qs["grid"].splitlines() == ["    0 1 2", "  0 # # # ", "  1 # v . ", "  2 # # # "]
    assert [o["label"] for o in qs["options"]] == ["0", "2", "1", "3", "4", "5"]
    assert state["episode"] == 2 and state["episodes_done"] == 1  # seed 55 is episode 2 of 2 (a resumed run)
    helper.answer(qs["id"], 0)
    th.join(5)
    letters = HelpRequest(0, "", (0, 11), np.full(12, 1 / 12), options=tuple(f"shelf {i}" for i in range(12)))
    th, _ = ask_in_thread(helper, letters)
    qs = helper.poll()["question"]
    assert sorted(o["label"] for o in qs["options"]) == list("ABCDEFGHIJKL") and qs["grid"] is None
    helper.answer(qs["id"], 11)
    th.join(5)


def _get(url, data=None, headers=None):
    req = urllib.request.Request(url, data=data, headers=headers or {})
    try:
        with urllib.request.urlopen(req, timeout=10) as r:
            return r.status, r.headers, r.read()
    except urllib.error.HTTPError as e:
        return e.code, e.headers, e.read()


def test_http_app_token_frames_answers_and_log(tmp_path):
    helper = WebHelper(1)
    log = InterventionLog(tmp_path / "run" / "interventions.jsonl")
    logged = LoggingHelper(helper, log, "r1", "web")
    with WebServer(helper, bind_socket("127.0.0.1", 0)) as server:
        base = server.url.split("?")[0].rstrip("/")
        tok = server.token
        assert server.url.startswith("http://127.0.0.1:") and f"?token={tok}" in server.url and len(tok) >= 30
        # every endpoint refuses a request without the token, or with a wrong one
        for path in ("/", "/api/state", "/api/frame/1", "/api/answer", "/favicon.ico", "/../../etc/passwd"):
            assert _get(base + path)[0] == 403, path
            assert _get(base + path + "?token=wrong")[0] == 403, path
        status, headers, body = _get(f"{base}/?token={tok}")
        assert (
            status == 200
            and b"help the robot" in body
            and "default-src 'none'" in headers["Content-Security-Policy"]
        )
        assert _get(f"{base}/api/state", headers={"X-Cofine-Token": tok})[0] == 200
        th, res = ask_in_thread(logged, request(t=1), helper)
        qid = json.loads(_get(f"{base}/api/state?token={tok}")[2])["question"]["id"]
        status, headers, png = _get(f"{base}/api/frame/{qid}?token={tok}")
        assert status == 200 and headers["Content-Type"] == "image/png" and png[:4] == b"\x89PNG"
        # nothing is served from disk: paths that would leave the app are simply unknown
        for path in ("/api/frame/..%2F..%2Fetc%2Fpasswd", "/api/frame/1/../../../etc/passwd", "/static/x"):
            assert _get(f"{base}{path}?token={tok}")[0] == 404, path
        answer = json.dumps({"question": qid, "action": 5}).encode()
        assert _get(f"{base}/api/answer?token={tok}", data=b"{not json")[0] == 400
        assert _get(f"{base}/api/answer?token={tok}", data=answer)[0] == 200
        status, _, body = _get(f"{base}/api/answer?token={tok}", data=answer)  # double click
        assert status == 409 and json.loads(body)["accepted"] is False
        th.join(5)
        assert res == {"answer": 5}
    log.close()
    lines = read_log(tmp_path / "run" / "interventions.jsonl")
    assert len(lines) == 1  # applied once
    line = lines[0]
    assert line["choice"] == 5 and line["in_set"] is False and line["expert_action"] == 2
    assert line["agrees_with_expert"] is False and line["source"] == "web" and line["step"] == 1
    s = summarize_log(lines)
    assert s["outside_set_rate"] == 1.0 and s["expert_agreement"] == 0.0 and s["n_episodes"] == 0


def test_page_is_self_contained():
    # no CDN, no remote font or script: the only URLs are the app's own relative paths
    assert "http://" not in PAGE and "https://" not in PAGE and "//cdn" not in PAGE
    assert "<script src" not in PAGE and "<link" not in PAGE and "@import" not in PAGE


def test_socket_faults(capsys):
    busy = socket.socket()
    busy.bind(("127.0.0.1", 0))
    busy.listen(1)
    port = busy.getsockname()[1]
    try:
        with pytest.raises(CofineError, match=f"port {port} on 127.0.0.1 is in use.*--port 0"):
            bind_socket("127.0.0.1", port)
    finally:
        busy.close()
    with pytest.raises(CofineError, match="not a loopback address.*--allow-remote"):
        bind_socket("0.0.0.0", 0)
    with pytest.raises(CofineError, match="--host nosuch.invalid cannot be resolved"):
        bind_socket("nosuch.invalid", 0, allow_remote=True)
    with pytest.raises(CofineError, match="--port -1"):
        bind_socket("127.0.0.1", -1)
    sock = bind_socket("0.0.0.0", 0, allow_remote=True)
    sock.close()
    assert "cofine: warning: serving on 0.0.0.0" in capsys.readouterr().err
    assert is_loopback("localhost") and is_loopback("127.0.0.2") and is_loopback("::1")
    assert not is_loopback("0.0.0.0") and not is_loopback("192.168.1.2") and not is_loopback("example.org")


EPISODE_LINE = {"kind": "cofine-episode", "run": "r", "outcome": "success", "success": True, "n_steps": 1,
                "n_help_requests": 0, "n_helped": 0}  # every field the reader checks


def test_log_lines_are_whole_and_an_existing_log_is_checked(tmp_path):
    path = tmp_path / "log.jsonl"
    with InterventionLog(path) as log:
        for i in range(3):
            log.append({**EPISODE_LINE, "i": i})
    assert [json.loads(x)["i"] for x in path.read_text().splitlines()] == [0, 1, 2]
    with InterventionLog(path) as log:  # appends
        log.append({**EPISODE_LINE, "i": 3})
    assert len(path.read_text().splitlines()) == 4
    with path.open("ab") as f:
        f.write(b'{"kind": "cofine-ep')  # a line torn by a crash
    assert len(read_log(path)) == 4  # the reader drops it
    with pytest.raises(CofineError, match="ends with a torn line"):
        InterventionLog(path)
    with pytest.raises(CofineError, match="cannot write interventions log"):
        InterventionLog(tmp_path / "log.jsonl" / "sub" / "x.jsonl")
