"""The web viewer's page as lfdlog serves it: a small HTTP proxy in front of Rerun's own
web viewer server that adds a Content-Security-Policy, so the browser sends no request
beyond the viewer's own address and its data server. (Rerun's page and wasm ask for its
telemetry host, GitHub's API, its examples manifest and a web font; the page keeps its
analytics setting in the browser, where no server setting reaches.)"""

from __future__ import annotations

import threading
import urllib.error
import urllib.request
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer

# Headers of Rerun's answer passed on (the rest, hop-by-hop or length, are set anew).
PASSED = ("content-type", "cache-control", "etag", "last-modified", "content-encoding")


def policy(data_origin: str) -> str:
    """The page may load only from itself and read only its data server."""
    return (
        "default-src 'self'; script-src 'self' 'unsafe-inline' 'wasm-unsafe-eval'; style-src 'self' 'unsafe-inline'; "
        f"img-src 'self' data: blob:; font-src 'self' data:; worker-src 'self' blob:; connect-src 'self' {data_origin}"
    )


def serve_page(bind: str, port: int, inner_port: int, data_origin: str) -> ThreadingHTTPServer:
    """Serve Rerun's web viewer (running on 127.0.0.1:``inner_port``) on ``bind:port``
    with the policy; returns the running server (``shutdown()`` to stop it)."""
    csp = policy(data_origin)

    class Page(BaseHTTPRequestHandler):
        def do_GET(self) -> None:  # noqa: N802 - http.server's name
            try:
                with urllib.request.urlopen(f"http://127.0.0.1:{inner_port}{self.path}", timeout=30) as got:
                    status, headers, body = got.status, got.headers, got.read()
            except urllib.error.HTTPError as e:
                status, headers, body = e.code, e.headers, e.read()
            except OSError as e:
                status, headers, body = 502, {"content-type": "text/plain"}, f"the Rerun web viewer is not up: {e}".encode()
            self.send_response(status)
            for name in PASSED:
                if headers.get(name):
                    self.send_header(name, headers.get(name))
            self.send_header("Content-Length", str(len(body)))
            self.send_header("Content-Security-Policy", csp)
            self.end_headers()
            self.wfile.write(body)

        def log_message(self, *_: object) -> None:
            pass  # quiet: the viewer fetches many files

    server = ThreadingHTTPServer((bind, port), Page)
    threading.Thread(target=server.serve_forever, daemon=True).start()
    return server
