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
from cofine.planner.interventions import InterventionLog, LoggingHelper, read_log, summarize_log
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


def test_state_abandons_when_the_page_goes_quiet_or_says_goodbye():
    clock = Clock()
    helper = WebHelper(1, abandon_after=10, leave_grace=3, clock=clock)
    th, res = ask_in_thread(helper, request())  # ask_in_thread's polls make the page "seen"
    clock.t += 9
    time.sleep(0.4)
    assert "error" not in res  # not yet: 9 s < 10 s
    clock.t += 2
    th.join(5)
    assert isinstance(res.get("error"), HelpAbandoned)
    # a page that never came is waited for (the next episode waits for a new page)
    helper2 = WebHelper(1, abandon_after=10, clock=clock)
    th2, res2 = ask_in_thread(helper2, request())
    helper2.leave()  # pagehide beacon ...
    clock.t += 1
    helper2.poll()  # ... but a reload polls again within the grace: still there
    clock.t += 5
    time.sleep(0.4)
    assert "error" not in res2
    helper2.leave()
    clock.t += 4
    th2.join(5)
    assert isinstance(res2.get("error"), HelpAbandoned)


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


def test_log_lines_are_whole_and_an_existing_log_is_checked(tmp_path):
    path = tmp_path / "log.jsonl"
    with InterventionLog(path) as log:
        for i in range(3):
            log.append({"kind": "cofine-episode", "run": "r", "i": i})
    assert [json.loads(x)["i"] for x in path.read_text().splitlines()] == [0, 1, 2]
    with InterventionLog(path) as log:  # appends
        log.append({"kind": "cofine-episode", "run": "r", "i": 3})
    assert len(path.read_text().splitlines()) == 4
    with path.open("ab") as f:
        f.write(b'{"kind": "cofine-ep')  # a line torn by a crash
    assert len(read_log(path)) == 4  # the reader drops it
    with pytest.raises(CofineError, match="ends with a torn line"):
        InterventionLog(path)
    with pytest.raises(CofineError, match="cannot write interventions log"):
        InterventionLog(tmp_path / "log.jsonl" / "sub" / "x.jsonl")
