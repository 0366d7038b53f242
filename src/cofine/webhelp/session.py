"""One `cofine plan` run's human help: the helper (terminal or web page), its server and the interventions log.

:class:`HelpSession` is a context manager. Entering it binds the port (so a port in use fails before the
model is loaded) and opens the log; :meth:`start` starts the server and prints the URL; leaving it, by
success, an error or Ctrl-C, stops the server at once and closes the log (every line is already
fsynced when written, so nothing is lost).
"""

from __future__ import annotations

import sys
from collections.abc import Mapping, Sequence
from pathlib import Path

from cofine.errors import CofineError
from cofine.planner.helpers import Helper, OracleHelper, TerminalHelper
from cofine.planner.interventions import InterventionLog, LoggingHelper, new_run_id
from cofine.planner.loop import Episode
from cofine.webhelp.state import WebHelper


class HelpSession:
    """Who answers (``web``, the terminal, or the ``oracle``) and where the answers are logged."""

    def __init__(
        self,
        n_episodes: int,
        *,
        oracle: bool = False,
        web: bool = False,
        log_path: str | Path | None = None,
        host: str = "127.0.0.1",
        port: int = 8765,
        allow_remote: bool = False,
        abandon_after: float = 600.0,
        ids: Mapping[tuple[str, int], str] | None = None,
        scenarios: Sequence[tuple[str, int]] | None = None,
    ):
        if web and oracle:
            raise CofineError("--web is for a person answering; drop --oracle (the expert needs no page)")
        if abandon_after <= 0:
            raise CofineError(f"--abandon-after {abandon_after:g} must be a positive number of seconds")
        self.n_episodes, self.oracle, self.web = n_episodes, oracle, web
        self.log_path = Path(log_path) if log_path is not None else None
        self.host, self.port, self.allow_remote = host, port, allow_remote
        self.abandon_after, self.ids = abandon_after, dict(ids or {})
        self.scenarios = list(scenarios) if scenarios is not None else None  # "episode k of n"
        self.run_id = new_run_id()
        self.log: InterventionLog | None = None
        self.web_helper: WebHelper | None = None
        self.server = None
        self._sock = None
        self.helper: Helper | None = None
        self.inner: Helper | None = None

    @property
    def source(self) -> str:
        return "oracle" if self.oracle else ("web" if self.web else "terminal")

    def __enter__(self) -> HelpSession:
        try:
            if self.web:
                from cofine.webhelp.server import bind_socket

                self._sock = bind_socket(self.host, self.port, self.allow_remote)
            if self.log_path is not None:
                self.log = InterventionLog(self.log_path)
        except BaseException:
            self.close()
            raise
        inner: Helper
        if self.web:
            self.web_helper = WebHelper(self.n_episodes, abandon_after=self.abandon_after, scenarios=self.scenarios)
            inner = self.web_helper
        else:
            inner = OracleHelper() if self.oracle else TerminalHelper(scenarios=self.scenarios)
        self.inner = inner
        self.helper = (
            LoggingHelper(inner, self.log, self.run_id, self.source, self.ids)
            if self.log is not None
            else inner
        )
        return self

    def start(self) -> None:
        """Start the web server (if any) and print where to answer and where answers go."""
        if self.log is not None:
            print(f"interventions log: {self.log.path} (run {self.run_id}; appended, one line per answer)")
        if self.web_helper is not None and self._sock is not None:
            from cofine.webhelp.server import WebServer

            self.server = WebServer(self.web_helper, self._sock, host=self.host).start()
            print(f"open this page to help the robot (Ctrl-C stops):\n    {self.server.url}", flush=True)

    @property
    def stop_requested(self) -> bool:
        """The person asked to stop the whole run (at the terminal, after "none")."""
        return bool(getattr(self.inner, "stop_requested", False))

    @property
    def abandoned_reason(self) -> str | None:
        """Why the last abandoned question was abandoned ("timeout"), where the helper says."""
        return getattr(self.inner, "last_abandoned", None)

    def on_step(self, t: int) -> None:
        if self.web_helper is not None:
            self.web_helper.on_step(t)

    def on_episode(self, ep: Episode) -> None:
        if isinstance(self.helper, LoggingHelper):
            self.helper.episode_done(ep)
        if self.web_helper is not None:
            self.web_helper.episode_done(ep)

    def finish(self, summary: dict, answers: Sequence[str] = (), linger_s: float = 5.0) -> None:
        """Show the summary (and ``answers``, the lines of the interventions summary the terminal prints)
        on the page and give a polling page up to ``linger_s`` to fetch it."""
        if self.web_helper is not None:
            self.web_helper.finish({**summary, "answers": list(answers)})
            if self.server is not None and not self.web_helper.wait_until_seen_finished(linger_s):
                print("(no page fetched the summary; it is printed here)", file=sys.stderr)

    def close(self) -> None:
        if self.server is not None:
            self.server.stop()
            self.server = None
        elif self._sock is not None:
            self._sock.close()
        self._sock = None
        if self.log is not None:
            self.log.close()

    def __exit__(self, *exc) -> None:
        self.close()
