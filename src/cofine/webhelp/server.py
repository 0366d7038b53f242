"""The local web server of the web helper: a Starlette app served by uvicorn in a background thread.

Security: the socket binds 127.0.0.1 unless ``allow_remote``; every request must carry the
per-run token (``?token=`` as in the printed URL, or the ``X-Cofine-Token`` header), else 403; the app
serves only its inline page and in-memory state (no file is read; the only file written is the run's
interventions log, by the planner side), so no endpoint can reach outside the run's output folder.
"""

from __future__ import annotations

import contextlib
import errno
import ipaddress
import secrets
import socket
import sys
import threading
import time
from typing import Any

from starlette.applications import Starlette
from starlette.requests import Request
from starlette.responses import HTMLResponse, JSONResponse, PlainTextResponse, Response
from starlette.routing import Route

from cofine.errors import CofineError
from cofine.io import parse_json
from cofine.webhelp.page import PAGE
from cofine.webhelp.state import WebHelper

LOOPBACK_NAMES = ("localhost",)
HEADERS = {
    "Cache-Control": "no-store",
    "Referrer-Policy": "no-referrer",
    "X-Content-Type-Options": "nosniff",
    "X-Frame-Options": "DENY",
}
CSP = (
    "default-src 'none'; img-src 'self'; style-src 'unsafe-inline'; script-src 'unsafe-inline'; "
    "connect-src 'self'; base-uri 'none'; form-action 'none'; frame-ancestors 'none'"
)


def is_loopback(host: str) -> bool:
    """True for localhost and loopback addresses (127.0.0.0/8, ::1)."""
    if host in LOOPBACK_NAMES:
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def bind_socket(host: str, port: int, allow_remote: bool = False) -> socket.socket:
    """A listening socket on (host, port); port 0 takes a free one. Errors are one-line CofineErrors."""
    if not 0 <= port <= 65535:
        raise CofineError(f"--port {port} is not a port number; give 1-65535, or 0 for a free port")
    try:
        family, kind, proto, _, addr = socket.getaddrinfo(host, port, type=socket.SOCK_STREAM)[0]
    except socket.gaierror as e:
        raise CofineError(
            f"--host {host} cannot be resolved ({e.strerror}); give an address such as 127.0.0.1"
        ) from None
    if not (is_loopback(host) or is_loopback(addr[0])):
        if not allow_remote:
            raise CofineError(
                f"--host {host} is not a loopback address: anyone who can reach it and sees the URL could "
                "answer for you; pass --allow-remote as well to serve on it anyway, or leave --host out (127.0.0.1)"
            )
        print(
            f"cofine: warning: serving on {host}, reachable from other machines; only the token in the URL "
            "protects the page (traffic is not encrypted)",
            file=sys.stderr,
        )
    sock = socket.socket(family, kind, proto)
    try:
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)  # TIME_WAIT, not a live listener
        sock.bind(addr)
        sock.listen(16)
    except OSError as e:
        sock.close()
        if e.errno == errno.EADDRINUSE:
            raise CofineError(
                f"port {port} on {host} is in use (another server, or another `cofine plan --web`); "
                "pass --port 0 to take a free port, or choose another --port"
            ) from None
        raise CofineError(
            f"cannot listen on {host}:{port} ({e.strerror}); choose another --host/--port"
        ) from None
    sock.setblocking(False)
    return sock


MAX_BODY = 4096  # bytes of a request body; an answer is ~40 (413 beyond, never buffered)


def allowed_hosts(sock: socket.socket, host: str | None = None) -> set[str]:
    """Host-header names the server answers to: loopback names, the bound address, this machine's names
    when bound to every address, and the ``--host`` given (defence in depth against DNS rebinding, where
    a page of another site reaches the server under that site's name; the token stops it already)."""
    bound = sock.getsockname()[0]
    names = {"localhost", "127.0.0.1", "::1", bound}
    if bound in ("0.0.0.0", "::"):
        names |= {socket.gethostname(), socket.getfqdn()}
    if host:
        names.add(host)
    return {n.lower().strip("[]") for n in names}


def _host_of(header: str) -> str:
    """The name of a Host header without its port: "127.0.0.1:8765" -> "127.0.0.1", "[::1]:80" -> "::1"."""
    header = header.strip().lower()
    if header.startswith("["):
        return header[1:].split("]", 1)[0]
    return header.rsplit(":", 1)[0] if header.count(":") == 1 else header


class TokenGate:
    """ASGI middleware: 403 for every HTTP request without the run's token, or (``hosts`` given) whose
    Host header names another host."""

    def __init__(self, app: Any, token: str, hosts: set[str] | None = None):
        self.app, self.token, self.hosts = app, token, hosts

    def _host_ok(self, scope: dict) -> bool:
        if self.hosts is None:
            return True
        host = next((v.decode("latin-1") for k, v in scope.get("headers", []) if k == b"host"), "")
        return _host_of(host) in self.hosts

    def _ok(self, scope: dict) -> bool:
        from urllib.parse import parse_qs

        given = parse_qs(scope.get("query_string", b"").decode("latin-1")).get("token", [""])[0]
        for name, value in scope.get("headers", []):
            if name == b"x-cofine-token":
                given = value.decode("latin-1")
        return secrets.compare_digest(given.encode(), self.token.encode())

    async def __call__(self, scope: dict, receive: Any, send: Any) -> None:
        if scope["type"] == "http" and not self._host_ok(scope):
            response = PlainTextResponse("403 forbidden: unknown Host header; open the URL that `cofine plan "
                                         "--web` printed\n", status_code=403, headers=HEADERS)
            await response(scope, receive, send)
            return
        if scope["type"] == "http" and not self._ok(scope):
            response = PlainTextResponse(
                "403 forbidden: this page needs the token of the URL that `cofine plan --web` printed\n",
                status_code=403,
                headers=HEADERS,
            )
            await response(scope, receive, send)
            return
        await self.app(scope, receive, send)


async def _read_answer(request: Request) -> tuple[int, int | None] | tuple[None, Response]:
    """(question, action) of an answer body, or (None, a 400/413 response saying why). The body is read
    up to MAX_BODY bytes and parsed with cofine's JSON limits (no NaN, 1e999, deep nesting, a key twice);
    both fields must be JSON integers (not true, 2.9 or "3"), the action may be null."""
    usage = 'send {"question": ID, "action": an option index or null}'

    def bad(reason: str, status: int = 400) -> tuple[None, Response]:
        return None, JSONResponse({"accepted": False, "reason": reason}, status, headers=HEADERS)

    declared = request.headers.get("content-length", "")
    if declared.isdigit() and int(declared) > MAX_BODY:
        return bad(f"the body is over {MAX_BODY} bytes; {usage}", 413)
    raw = b""
    async for chunk in request.stream():
        raw += chunk
        if len(raw) > MAX_BODY:
            return bad(f"the body is over {MAX_BODY} bytes; {usage}", 413)
    try:
        body = parse_json(raw.decode("utf-8"), "the body", usage, jsonl=True)
    except (CofineError, UnicodeDecodeError) as e:
        return bad(str(e) if isinstance(e, CofineError) else f"the body is not UTF-8; {usage}")
    if not isinstance(body, dict) or "question" not in body or "action" not in body:
        return bad(usage)
    qid, action = body["question"], body["action"]
    if isinstance(qid, bool) or not isinstance(qid, int):
        return bad(f"question must be an integer, got {qid!r}; {usage}")
    if action is not None and (isinstance(action, bool) or not isinstance(action, int)):
        return bad(f"action must be an integer option index or null, got {action!r}; {usage}")
    return qid, action


def make_app(helper: WebHelper, token: str, hosts: set[str] | None = None) -> TokenGate:
    """The Starlette app (page, state, frame, answer) behind the token gate (and the Host allow-list)."""

    async def page(request: Request) -> Response:
        return HTMLResponse(PAGE, headers={**HEADERS, "Content-Security-Policy": CSP})

    async def state(request: Request) -> Response:
        return JSONResponse(helper.poll(), headers=HEADERS)

    async def frame(request: Request) -> Response:
        png = helper.frame(int(request.path_params["qid"]))
        if png is None:
            return PlainTextResponse("no such frame: the question is no longer open\n", 404, headers=HEADERS)
        return Response(png, media_type="image/png", headers=HEADERS)

    async def answer(request: Request) -> Response:
        qid, action = await _read_answer(request)
        if qid is None:
            return action  # the 400/413 response
        ok, reason = helper.answer(qid, action)
        return JSONResponse({"accepted": ok, "reason": reason}, 200 if ok else 409, headers=HEADERS)

    routes = [
        Route("/", page),
        Route("/api/state", state),
        Route("/api/frame/{qid:int}", frame),
        Route("/api/answer", answer, methods=["POST"]),
    ]
    return TokenGate(Starlette(routes=routes), token, hosts)


class WebServer:
    """uvicorn serving :func:`make_app` on an already bound socket, in a daemon thread."""

    def __init__(self, helper: WebHelper, sock: socket.socket, token: str | None = None, host: str | None = None):
        import uvicorn

        self.token = token or secrets.token_urlsafe(24)
        self.sock = sock
        config = uvicorn.Config(
            make_app(helper, self.token, allowed_hosts(sock, host)),
            log_config=None,
            log_level="warning",
            access_log=False,
            lifespan="off",
        )
        self.server = uvicorn.Server(config)
        self.thread = threading.Thread(
            target=self.server.run, kwargs={"sockets": [sock]}, name="cofine-web", daemon=True
        )

    @property
    def url(self) -> str:
        host, port = self.sock.getsockname()[:2]
        if self.sock.family == socket.AF_INET6:
            host = f"[{host}]"
        if host in ("0.0.0.0", "[::]"):
            host = socket.gethostname()
        return f"http://{host}:{port}/?token={self.token}"

    def start(self, timeout: float = 10.0) -> WebServer:
        self.thread.start()
        deadline = time.monotonic() + timeout
        while not self.server.started:
            if not self.thread.is_alive() or time.monotonic() > deadline:
                raise CofineError("the web server did not start; see the messages above")
            time.sleep(0.02)
        return self

    def stop(self, timeout: float = 3.0) -> None:
        """Stop at once: open connections are closed, the thread is joined (it is a daemon anyway)."""
        self.server.should_exit = True
        self.server.force_exit = True
        if self.thread.is_alive():
            self.thread.join(timeout)
        with contextlib.suppress(OSError):
            self.sock.close()

    def __enter__(self) -> WebServer:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()
