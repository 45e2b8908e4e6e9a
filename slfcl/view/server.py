"""Serving the viewer's files on 127.0.0.1 with the standard library (http.server in a thread),
from memory: ``with serve(files) as url: ...`` or ``ViewServer(files).start()``."""
from __future__ import annotations

import mimetypes
import threading
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from urllib.parse import unquote, urlparse

TYPES = {".html": "text/html; charset=utf-8", ".js": "text/javascript; charset=utf-8", ".json": "application/json",
         ".glsl": "text/plain; charset=utf-8", ".bin": "application/octet-stream", ".glb": "model/gltf-binary"}


class ViewServer:
    """The files ({relative path: bytes}) on http://127.0.0.1:PORT/ (port 0: any free one)."""

    def __init__(self, files: dict, port: int = 0, host: str = "127.0.0.1"):
        if isinstance(port, bool) or not isinstance(port, int) or not 0 <= port < 65536:
            raise ValueError(f"port must be an integer in [0, 65535], got {port!r}")
        self.files = dict(files)
        files_ref = self.files

        class Handler(BaseHTTPRequestHandler):
            def do_GET(self):                       # noqa: N802 (http.server's name)
                rel = unquote(urlparse(self.path).path).lstrip("/") or "index.html"
                data = files_ref.get(rel)
                if data is None:
                    self.send_error(404, f"no {rel}")
                    return
                ext = "." + rel.rsplit(".", 1)[-1] if "." in rel else ""
                self.send_response(200)
                self.send_header("Content-Type", TYPES.get(ext) or mimetypes.guess_type(rel)[0] or "application/octet-stream")
                self.send_header("Content-Length", str(len(data)))
                self.send_header("Cache-Control", "no-store")
                self.end_headers()
                self.wfile.write(data)

            def log_message(self, *args):           # quiet: the command prints its own lines
                pass

        try:
            self.httpd = ThreadingHTTPServer((host, port), Handler)
        except OSError as e:
            raise OSError(f"cannot serve on {host}:{port}: {e.strerror or e}") from None
        self.httpd.daemon_threads = True
        self.thread = None

    @property
    def url(self) -> str:
        host, port = self.httpd.server_address[:2]
        return f"http://{host}:{port}/"

    def start(self) -> "ViewServer":
        self.thread = threading.Thread(target=self.httpd.serve_forever, name="slfcl-view", daemon=True)
        self.thread.start()
        return self

    def stop(self) -> None:
        self.httpd.shutdown()
        self.httpd.server_close()

    def __enter__(self):
        return self.start()

    def __exit__(self, *exc):
        self.stop()
