"""``factory browse --serve``: the site over HTTP, on the loopback interface unless told otherwise."""

from __future__ import annotations

import functools
from http.server import SimpleHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path

DEFAULT_HOST = "127.0.0.1"


class _QuietHandler(SimpleHTTPRequestHandler):
    def log_message(self, format: str, *args: object) -> None:  # one line per request would drown the terminal
        pass


def site_server(folder: str | Path, host: str = DEFAULT_HOST, port: int = 0) -> ThreadingHTTPServer:
    """An HTTP server (not yet serving: call ``serve_forever``) of the files under ``folder`` at ``host``:``port``
    (0: a free port, read it from ``server_address``). It serves nothing outside ``folder``."""
    handler = functools.partial(_QuietHandler, directory=str(Path(folder).absolute()))
    return ThreadingHTTPServer((host, port), handler)
