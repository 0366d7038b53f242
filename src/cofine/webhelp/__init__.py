"""The web helper: a local page where a person sees the robot's frame and answers its help requests.

``cofine plan --web`` starts :class:`~cofine.webhelp.server.WebServer` (Starlette on uvicorn, bound to
127.0.0.1, per-run token) around a :class:`~cofine.webhelp.state.WebHelper`, the planner's helper.
"""

from cofine.webhelp.server import WebServer, bind_socket, is_loopback, make_app
from cofine.webhelp.state import WebHelper

__all__ = ["WebHelper", "WebServer", "bind_socket", "is_loopback", "make_app"]
