"""NaVILA-Bench's VLM protocol, both ends, so that our simulator can query an unchanged NaVILA-Bench
server and NaVILA-Bench can query our navigators.

One request per connection: the client sends an 8-byte big-endian length and that many bytes of JSON
``{"images": [8 base64 JPEG], "query": instruction}``; the server answers with an 8-byte length and a JSON
string, the model's text. Both sides read in a loop until the announced length has arrived. The protocol
has no error channel; our server answers a malformed request with a JSON object ``{"error": ...}``
(NaVILA-Bench's own clients never send one), and our client raises it as a NavigatorError.
"""

from __future__ import annotations

import json
import socket
import socketserver
import threading
import time

from vla_bridge.actions import NavAction, parse_action
from vla_bridge.errors import NavigatorError, NavigatorUnreachable
from vla_bridge.history import NUM_FRAMES, select_frames
from vla_bridge.navigator import Navigator
from vla_bridge.observation import Observation
from vla_bridge.remote.http_server import LOOPBACK_HOST, ServerLimits, is_loopback
from vla_bridge.remote.retry import call_with_retries
from vla_bridge.remote.wire import (
    RequestError,
    answer_text,
    encode_frames,
    request_frames,
    request_instruction,
    request_json,
)

LENGTH_BYTES = 8
#: a client reads at most this much of an answer (a text action is tens of bytes)
MAX_ANSWER_BYTES = 1024 * 1024
_RETRY_ON = (ConnectionRefusedError, ConnectionResetError, ConnectionAbortedError, BrokenPipeError)


class ClosedEarly(ConnectionError):
    """The peer closed the connection before the announced length arrived."""


def recv_exactly(sock: socket.socket, n: int, deadline: float) -> bytes:
    """Exactly ``n`` bytes, reading in a loop; TimeoutError past the monotonic ``deadline``."""
    chunks, got = [], 0
    while got < n:
        remaining = deadline - time.monotonic()
        if remaining <= 0:
            raise TimeoutError(f"read {got} of {n} bytes before the deadline")
        sock.settimeout(remaining)
        chunk = sock.recv(min(n - got, 1 << 16))
        if not chunk:
            raise ClosedEarly(f"connection closed after {got} of {n} bytes")
        chunks.append(chunk)
        got += len(chunk)
    return b"".join(chunks)


def send_message(sock: socket.socket, payload: object) -> None:
    data = json.dumps(payload).encode("utf-8")
    sock.sendall(len(data).to_bytes(LENGTH_BYTES, "big") + data)


def recv_message(sock: socket.socket, max_bytes: int, deadline: float) -> bytes:
    size = int.from_bytes(recv_exactly(sock, LENGTH_BYTES, deadline), "big")
    if size > max_bytes:
        raise RequestError(413, f"announced length {size} exceeds the {max_bytes} byte limit")
    return recv_exactly(sock, size, deadline)


def parse_navila_request(body: bytes, limits: ServerLimits) -> Observation:
    payload = request_json(body)
    instruction = request_instruction(payload, "query", limits.max_instruction_chars)
    if "images" not in payload:
        raise RequestError(422, "images: missing")
    frames = request_frames(payload["images"], NUM_FRAMES, limits.max_frame_side_px)
    return Observation(frames=frames, instruction=instruction, elapsed_s=0.0)


class NavilaTCPServer(socketserver.ThreadingTCPServer):
    """Serves a navigator in NaVILA-Bench's protocol; connections are handled on threads, at most
    ``limits.max_connections`` at once, the navigator is called under a lock (navigators need not be
    thread-safe)."""

    daemon_threads = True
    allow_reuse_address = True

    def __init__(
        self,
        navigator: Navigator,
        host: str = LOOPBACK_HOST,
        port: int = 54321,
        limits: ServerLimits | None = None,
        io_timeout_s: float = 30.0,
        allow_remote: bool = False,
    ):
        if not is_loopback(host) and not allow_remote:
            raise ValueError(
                f"binding NaVILA-Bench's protocol to {host!r}: it has no authentication; bind to loopback "
                "and tunnel (ssh -L), or pass allow_remote=True"
            )
        self.navigator, self.limits, self.io_timeout_s = navigator, limits or ServerLimits(), io_timeout_s
        self._lock = threading.Lock()
        self._slots = threading.BoundedSemaphore(self.limits.max_connections)
        self._thread: threading.Thread | None = None
        super().__init__((host, port), _Handler)

    def verify_request(self, request: socket.socket, client_address: object) -> bool:
        """A connection over the cap is closed at once, before it gets a thread."""
        return self._slots.acquire(blocking=False)

    def process_request_thread(self, request: socket.socket, client_address: object) -> None:
        try:
            super().process_request_thread(request, client_address)
        finally:
            self._slots.release()

    @property
    def port(self) -> int:
        return self.server_address[1]

    def answer(self, body: bytes) -> object:
        """The JSON to send back for one request body."""
        try:
            observation = parse_navila_request(body, self.limits)
        except RequestError as exc:
            return {"error": exc.detail, "status": exc.status}
        try:
            with self._lock:
                action = self.navigator.act(observation)
        except Exception as exc:  # the navigator's failure is this request's answer, not the server's end
            return {"error": f"navigator failed: {exc!r}", "status": 500}
        return answer_text(action)

    def start(self) -> NavilaTCPServer:
        """Serve on a background thread."""
        self._thread = threading.Thread(target=self.serve_forever, name="navila-tcp", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        self.shutdown()
        self.server_close()
        if self._thread is not None:
            self._thread.join(timeout=5.0)

    def __enter__(self) -> NavilaTCPServer:
        return self.start()

    def __exit__(self, *exc_info: object) -> None:
        self.stop()


class _Handler(socketserver.BaseRequestHandler):
    server: NavilaTCPServer

    def handle(self) -> None:
        deadline = time.monotonic() + self.server.io_timeout_s
        try:
            body = recv_message(self.request, self.server.limits.max_request_bytes, deadline)
        except RequestError as exc:
            reply: object = {"error": exc.detail, "status": exc.status}
        except (OSError, TimeoutError):
            return  # the client went away or stalled; nobody to answer
        else:
            reply = self.server.answer(body)
        try:
            self.request.settimeout(self.server.io_timeout_s)
            send_message(self.request, reply)
        except OSError:
            return


class NavilaTCPNavigator(Navigator):
    """Queries a NaVILA-Bench VLM server (theirs or ours); one connection per query, as theirs expects."""

    def __init__(
        self,
        host: str,
        port: int,
        connect_timeout_s: float = 5.0,
        read_timeout_s: float = 60.0,
        retries: int = 2,
        backoff_s: float = 0.2,
    ):
        self.host, self.port = host, port
        self.connect_timeout_s, self.read_timeout_s = connect_timeout_s, read_timeout_s
        self.retries, self.backoff_s = retries, backoff_s

    @property
    def address(self) -> str:
        return f"navila-tcp://{self.host}:{self.port}"

    def _exchange(self, request: dict) -> object:
        with socket.create_connection((self.host, self.port), timeout=self.connect_timeout_s) as sock:
            send_message(sock, request)
            answer = recv_message(sock, MAX_ANSWER_BYTES, time.monotonic() + self.read_timeout_s)
        return json.loads(answer)

    def act(self, observation: Observation) -> NavAction:
        request = {
            "images": encode_frames(select_frames(observation.frames)),
            "query": observation.instruction,
        }
        try:
            answer = call_with_retries(
                lambda: self._exchange(request),
                _RETRY_ON + (ClosedEarly,),
                self.retries,
                self.backoff_s,
                self.address,
            )
        except TimeoutError as exc:
            raise NavigatorUnreachable(
                f"{self.address}: no answer within {self.read_timeout_s} s ({exc})"
            ) from exc
        except RequestError as exc:
            raise NavigatorError(f"{self.address}: {exc.detail}") from exc
        except OSError as exc:
            raise NavigatorUnreachable(f"{self.address}: {exc!r}") from exc
        except ValueError as exc:
            raise NavigatorError(f"{self.address}: {exc!r}") from exc
        if isinstance(answer, str):
            return parse_action(answer)
        if isinstance(answer, dict) and "error" in answer:
            raise NavigatorError(f"{self.address}: server refused the request: {answer['error']}")
        raise NavigatorError(f"{self.address}: answer is not a JSON string: {answer!r:.200}")
