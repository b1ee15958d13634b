"""Rerun's web viewer and a run's recordings on one port, for a box without a display.

One HTTP server on HOST:PORT answers `/recordings/...` from the run's folder and passes every other GET
to rerun's own web-viewer server (the `rerun` command, bound to loopback on a free port), so a single
SSH tunnel (`ssh -L PORT:127.0.0.1:PORT host`) reaches both and the recordings are same-origin to the
viewer (no CORS). Nothing here starts a gRPC server.
"""

from __future__ import annotations

import contextlib
import html
import shutil
import signal
import socket
import subprocess
import tempfile
import threading
import urllib.error
import urllib.request
from dataclasses import dataclass
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path
from urllib.parse import quote, unquote, urlencode

from navsim.support.argtypes import bind_error
from navsim.support.rerun_process import LOOPBACK_HOST, rerun_binary, start, stop, wait_until_listening

#: rerun's own default web-viewer port
DEFAULT_PORT = 9090
RECORDINGS_PATH = "/recordings/"
#: more recordings than this open from the index page, one at a time, not all in one viewer URL
MAX_URLS = 20
#: a client that sends nothing for this long (a half-sent request, a stalled download) is dropped
REQUEST_TIMEOUT_S = 30.0
#: at most this much of a requested name is echoed in a 404
MAX_NAME_SHOWN = 200
_CHUNK_BYTES = 1 << 20
#: signals that end `serve` as Ctrl-C does (Windows has no SIGHUP)
ENDING_SIGNALS = tuple(getattr(signal, name) for name in ("SIGTERM", "SIGHUP") if hasattr(signal, name))


@dataclass(frozen=True)
class Recordings:
    """The files served, by the name they have under /recordings/ (relative to their folder)."""

    by_name: dict[str, Path]

    @classmethod
    def of(cls, files: list[Path], root: Path) -> Recordings:
        return cls({_name(f, root): f for f in files})


def _name(file: Path, root: Path) -> str:
    try:
        return file.relative_to(root).as_posix()
    except ValueError:
        return file.name


def public_base(host: str, port: int) -> str:
    """The origin to print: the bound host, or this machine's name when bound to every interface."""
    shown = socket.gethostname() if host in ("0.0.0.0", "::", "") else host
    return f"http://{shown}:{port}"


def recording_url(base: str, name: str) -> str:
    return f"{base}{RECORDINGS_PATH}{quote(name)}"


def viewer_url(base: str, names: list[str]) -> str:
    """The viewer page that opens these recordings (one `url` parameter each)."""
    return f"{base}/?" + urlencode([("url", recording_url(base, n)) for n in names])


def index_html(base: str, recordings: Recordings) -> str:
    rows = "\n".join(
        f'<li><a href="{html.escape(viewer_url(base, [n]))}">{html.escape(n)}</a></li>'
        for n in sorted(recordings.by_name)
    )
    count = len(recordings.by_name)
    return f"<!doctype html><title>recordings</title><h1>{count} recordings</h1><ul>\n{rows}\n</ul>"


def _handler(recordings: Recordings, base: str, upstream: str) -> type[BaseHTTPRequestHandler]:
    class Handler(BaseHTTPRequestHandler):
        timeout = REQUEST_TIMEOUT_S

        def log_message(self, format: str, *args) -> None:  # noqa: A002 - stdlib's signature
            pass

        def do_GET(self) -> None:  # noqa: N802 - stdlib's name
            with contextlib.suppress(BrokenPipeError, ConnectionResetError):  # the browser left mid-answer
                self._answer(self.path.split("?", 1)[0])

        def _answer(self, path: str) -> None:
            if not (path.isascii() and path.isprintable()):  # a browser percent-encodes anything else
                self.send_error(400, explain="the path must be printable ASCII (percent-encoded)")
            elif path in (RECORDINGS_PATH, RECORDINGS_PATH.rstrip("/")):
                self._send_bytes(index_html(base, recordings).encode(), "text/html; charset=utf-8")
            elif path.startswith(RECORDINGS_PATH):
                self._send_recording(unquote(path[len(RECORDINGS_PATH) :]))
            elif path.startswith("/"):
                self._proxy()
            else:
                self.send_error(400, explain="expected a path starting with /")

        def _send_bytes(self, body: bytes, content_type: str) -> None:
            self.send_response(200)
            self.send_header("Content-Type", content_type)
            self.send_header("Content-Length", str(len(body)))
            self.end_headers()
            self.wfile.write(body)

        def _send_recording(self, name: str) -> None:
            file = recordings.by_name.get(name)  # only the listed files: no path from the request is opened
            if file is None or not file.is_file():
                self.send_error(404, explain=f"no recording {name[:MAX_NAME_SHOWN]!r}")
                return
            self.send_response(200)
            self.send_header("Content-Type", "application/octet-stream")
            self.send_header("Content-Length", str(file.stat().st_size))
            self.end_headers()
            with open(file, "rb") as f:
                shutil.copyfileobj(f, self.wfile, _CHUNK_BYTES)

        def _proxy(self) -> None:
            try:
                answer = urllib.request.urlopen(upstream + self.path, timeout=60)
            except urllib.error.HTTPError as exc:  # its 404s reach the browser as they are
                answer = exc
            except OSError as exc:
                self.send_error(502, explain=f"rerun's web viewer did not answer: {exc}")
                return
            with answer:
                self._relay(answer.getcode(), answer.headers, answer)

        def _relay(self, status: int, headers, body) -> None:
            self.send_response(status)
            for key in ("Content-Type", "Cache-Control"):
                if headers.get(key):
                    self.send_header(key, headers[key])
            self.end_headers()
            shutil.copyfileobj(body, self.wfile, _CHUNK_BYTES)

        def __getattr__(self, name: str):
            """Any other method (`do_POST`, `do_HEAD`, ...) is the client's mistake: 405, not stdlib's 501."""
            if name.startswith("do_"):
                return lambda: self.send_error(405, "this server only answers GET")
            raise AttributeError(name)

    return Handler


class _Server(ThreadingHTTPServer):
    request_queue_size = 64  # a browser opens several connections at once


def bind(host: str, port: int) -> ThreadingHTTPServer:
    """The public server's socket, bound before anything else starts; a taken port is one InputError line."""
    try:
        return _Server((host, port), BaseHTTPRequestHandler)
    except OSError as exc:
        raise bind_error(host, port, exc) from exc


def _free_loopback_port() -> int:
    with socket.socket() as s:
        s.bind((LOOPBACK_HOST, 0))
        return s.getsockname()[1]


def start_viewer_assets(first_url: str, log: Path) -> tuple[subprocess.Popen, str]:
    """rerun's web-viewer server (HTML, JS, Wasm) on loopback. Given an http URL of a recording it serves
    only the viewer: no gRPC server starts, and the recordings come from our server."""
    port = _free_loopback_port()
    cmd = [rerun_binary(), "--serve-web", "--bind", LOOPBACK_HOST, "--web-viewer-port", str(port), first_url]
    proc = start(cmd, log, ends_with_parent=True)
    try:
        wait_until_listening(proc, port, log, "rerun's web viewer")
    except BaseException:
        stop(proc)
        raise
    return proc, f"http://{LOOPBACK_HOST}:{port}"


def _interrupt(signum, frame) -> None:
    raise KeyboardInterrupt


def _announce(text: str) -> None:
    print(text, flush=True)


def serve(recordings: Recordings, server: ThreadingHTTPServer, *, announce=_announce) -> None:
    """Serve until Ctrl-C, SIGTERM or SIGHUP (the terminal closed, an SSH session dropped) on a server from
    `bind`, which the caller binds before any slow work so that a taken port fails at once."""
    host, port = server.server_address[:2]
    base = public_base(host, port)
    names = sorted(recordings.by_name)
    with tempfile.TemporaryDirectory(prefix="navsim-view-") as tmp:
        proc, previous = None, {s: signal.getsignal(s) for s in ENDING_SIGNALS}
        in_main = threading.current_thread() is threading.main_thread()
        try:
            if in_main:  # these end it as Ctrl-C does, so the rerun child and the temporary folder go too
                for s in ENDING_SIGNALS:
                    signal.signal(s, _interrupt)
            proc, upstream = start_viewer_assets(recording_url(base, names[0]), Path(tmp) / "rerun.log")
            server.RequestHandlerClass = _handler(recordings, base, upstream)
            announce(_instructions(base, names, port))
            server.serve_forever()
        except KeyboardInterrupt:
            pass
        finally:
            if in_main:
                for s, handler in previous.items():
                    signal.signal(s, handler)
            server.server_close()
            if proc is not None:
                stop(proc)


def _instructions(base: str, names: list[str], port: int) -> str:
    where = (
        f"open {viewer_url(base, names)}"
        if len(names) <= MAX_URLS
        else f"{len(names)} recordings: pick one at {base}{RECORDINGS_PATH}"
    )
    return (
        f"serving rerun's web viewer and {len(names)} recording(s) on {base}\n{where}\n"
        f"from another machine: ssh -L {port}:127.0.0.1:{port} HOST, then open the same URL there\n"
        "Ctrl-C to stop"
    )
