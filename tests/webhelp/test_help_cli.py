"""`cofine plan --web` faults from the command line: a port in use, and Ctrl-C mid-episode (a subprocess)."""

from __future__ import annotations

import json
import signal
import socket

import pytest
from web_run import GOTO, PlanProcess, api, expert_plan, http, make_tiny_calibration, wait_question

from cofine.cli.main import main
from proctools import HANG_S, Clock


def test_port_in_use_fails_before_anything_is_written(tmp_path, capsys, make_scores):
    calib = make_tiny_calibration(tmp_path, make_scores)
    busy = socket.socket()
    busy.bind(("127.0.0.1", 0))
    busy.listen(1)
    port = busy.getsockname()[1]
    log = tmp_path / "out" / "interventions.jsonl"
    capsys.readouterr()
    try:
        argv = ["plan", "--calibration", str(calib), "--model", "tiny", "--web", "--port", str(port)]
        assert main([*argv, "--interventions", str(log)]) == 2
    finally:
        busy.close()
    err = capsys.readouterr().err
    assert err.startswith(f"cofine: error: port {port} on 127.0.0.1 is in use") and "--port 0" in err
    assert not log.exists() and not log.parent.exists()


@pytest.mark.slow
def test_ctrl_c_stops_the_server_at_once_with_the_log_flushed(tmp_path, make_scores):
    calib = make_tiny_calibration(tmp_path, make_scores)
    log = tmp_path / "run" / "interventions.jsonl"
    seed = 34
    plan = expert_plan(GOTO, seed)
    argv = ["plan", "--calibration", str(calib), "--model", "tiny", "--family", "GoTo", "--seed", str(seed)]
    proc = PlanProcess([*argv, "--web", "--port", "0", "--interventions", str(log)], cwd=tmp_path)
    try:
        url = proc.url()
        state = wait_question(url, timeout=HANG_S)
        qid = state["question"]["id"]
        assert http(api(url, "/api/answer"), {"question": qid, "action": plan[0]})[0] == 200
        wait_question(url, after=qid, timeout=HANG_S)  # the second question is open: the person is "thinking"
        port = int(url.split(":")[2].split("/")[0])
        clock = Clock(proc.proc)
        proc.proc.send_signal(signal.SIGINT)
        stopped_in = clock.until_exit("plan --web after Ctrl-C")
        rc, out, err = proc.finish()
    finally:
        proc.kill()
    assert rc == 130 and "cofine: interrupted" in err, (rc, out, err)
    # "at once": it does not wait for the open question's answer (which never comes). The process's own
    # time (proctools.Clock: what a starved shared CPU adds is not counted); idle, it takes about 1 s.
    assert stopped_in < 60, stopped_in
    lines = [json.loads(x) for x in log.read_text().splitlines()]  # every answer given is on disk, whole
    assert len(lines) == 2 and lines[0]["choice"] == plan[0] and lines[0]["agrees_with_expert"] is True
    # the question open at Ctrl-C is abandoned, and the log says why: the run was stopped
    assert (lines[1]["outcome"], lines[1]["reason"], lines[1]["step"]) == ("abandoned", "stopped", 1)
    with pytest.raises(OSError):  # the server is gone
        socket.create_connection(("127.0.0.1", port), timeout=2)
