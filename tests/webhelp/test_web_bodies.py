"""Hostile answer bodies (with the token): 400 with a reason or 413, never a 500 or an ASGI traceback on
the person's terminal; only JSON integers are answers; a Host header naming another host is refused."""

from __future__ import annotations

import http.client
import json

import pytest

from cofine.webhelp.server import MAX_BODY, WebServer, bind_socket
from cofine.webhelp.state import WebHelper


@pytest.fixture
def server():
    with WebServer(WebHelper(1), bind_socket("127.0.0.1", 0)) as s:
        yield s


def _post(server, body: bytes, host: str | None = None, path: str = "/api/answer"):
    h, p = server.sock.getsockname()[:2]
    conn = http.client.HTTPConnection(h, p, timeout=20)
    headers = {"X-Cofine-Token": server.token, "Content-Type": "application/json"}
    if host is not None:
        headers["Host"] = host
    conn.request("POST", path, body=body, headers=headers)
    r = conn.getresponse()
    out = r.status, r.read()
    conn.close()
    return out


@pytest.mark.parametrize(
    "body",
    [b'{"question": 1e999, "action": 1}', b'{"question": 1, "action": 1e999}', b"[" * 4000,
     b'{"question": ' + b"9" * 200 + b', "action": 1}', b'{"question": NaN, "action": 1}',
     b'{"question": 1, "action": true}', b'{"question": 1, "action": 2.9}', b'{"question": 1, "action": "3"}',
     b'{"question": "1", "action": 1}', b'{"question": true, "action": 1}', b'{"question": 1, "action": [1]}',
     b'{"question": 1, "question": 2, "action": 1}', b'{"question": 1}', b"[1, 2]", b"\xff\xfe", b"",
     b'{"question": 1, "action": "\\ud800"}'],
)  # fmt: skip
def test_bad_bodies_are_400(server, body, capfd):
    status, text = _post(server, body)
    assert status == 400, (status, text)
    assert json.loads(text)["accepted"] is False and json.loads(text)["reason"]
    assert "Traceback" not in capfd.readouterr().err


def test_a_big_body_is_413_and_not_buffered(server, capfd):
    assert _post(server, b'{"question": 1, "action": 1, "pad": "' + b"x" * MAX_BODY + b'"}')[0] == 413
    assert _post(server, b" " * (10 * MAX_BODY))[0] == 413
    assert _post(server, b"[" * 100_000)[0] == 413
    assert "Traceback" not in capfd.readouterr().err


def test_integers_reach_the_helper(server):
    status, text = _post(server, b'{"question": 1, "action": null}')
    assert status == 409 and "not open" in json.loads(text)["reason"]  # well-formed; no question is open


@pytest.mark.parametrize("host", ["evil.example", "evil.example:80", "127.0.0.1.evil.example"])
def test_unknown_host_header_is_403(server, host):
    assert _post(server, b'{"question": 1, "action": 1}', host=host)[0] == 403


@pytest.mark.parametrize("host", ["127.0.0.1", "localhost", "LOCALHOST:1234"])
def test_loopback_host_headers_are_served(server, host):
    h, p = server.sock.getsockname()[:2]
    assert _post(server, b'{"question": 1, "action": 1}', host=host.replace("1234", str(p)))[0] == 409
