"""Remote navigators against real servers on 127.0.0.1: our HTTP protocol and NaVILA-Bench's TCP one."""

from __future__ import annotations

import base64
import contextlib
import io
import json
import logging
import queue
import socket
import struct
import subprocess
import sys
import threading
import time
import zlib

import httpx
import numpy as np
import pytest
from PIL import Image

from tests.ports import free_port
from vla_bridge.actions import ActionKind, NavAction, parse_action
from vla_bridge.errors import NavigatorError
from vla_bridge.history import select_frames
from vla_bridge.navigator import Navigator
from vla_bridge.observation import Observation
from vla_bridge.remote.http_client import HTTPNavigator
from vla_bridge.remote.http_server import BackgroundHTTPServer, ServerLimits, check_binding
from vla_bridge.remote.navila_tcp import NavilaTCPNavigator, NavilaTCPServer, recv_message, send_message
from vla_bridge.remote.wire import encode_frame, encode_frames

HOST = "127.0.0.1"
LEFT_30 = "The next action is turn left 30 degrees"


def frames(n: int, seed: int = 0) -> tuple[np.ndarray, ...]:
    rng = np.random.default_rng(seed)
    return tuple(rng.integers(0, 256, (24, 32, 3), dtype=np.uint8) for _ in range(n))


class EchoNavigator(Navigator):
    """Answers each instruction with itself as the model's text; records what the server handed it."""

    def __init__(self, delay_s: float = 0.0):
        self.delay_s = delay_s
        self.batches: list[int] = []
        self.seen: list[Observation] = []

    def act(self, observation: Observation) -> NavAction:
        return self.act_batch([observation])[0]

    def act_batch(self, observations):
        time.sleep(self.delay_s)
        self.batches.append(len(observations))
        self.seen.extend(observations)
        return [parse_action(o.instruction) for o in observations]


class BlockingNavigator(Navigator):
    """Hangs until released (bounded), like a wedged GPU server."""

    def __init__(self):
        self.release = threading.Event()

    def act(self, observation: Observation) -> NavAction:
        self.release.wait(timeout=20)
        return parse_action("stop")


class FailingNavigator(Navigator):
    def act(self, observation: Observation) -> NavAction:
        raise RuntimeError("CUDA out of memory")


def png(width: int, height: int) -> str:
    buffer = io.BytesIO()
    Image.new("RGB", (width, height)).save(buffer, format="PNG")
    return base64.b64encode(buffer.getvalue()).decode()


def dds_header() -> str:
    """A DDS header with an unknown pixel format (PIL's DDS reader raises NotImplementedError on it)."""
    header = struct.pack("<3I", 0x1007, 4, 4) + bytes(56) + struct.pack("<4I", 32, 0x4, 0x58585858, 0)
    return base64.b64encode(b"DDS " + struct.pack("<I", 124) + header.ljust(120, b"\0")).decode()


def png_with_a_broken_second_chunk() -> str:
    """A PNG whose pixels are split over two chunks, the second of type ``ID#T``: it opens, and PIL's
    decoder raises SyntaxError only when the pixels are read."""
    data = base64.b64decode(png(32, 24))
    start = data.index(b"IDAT") - 4
    (size,) = struct.unpack(">I", data[start : start + 4])
    pixels = data[start + 8 : start + 8 + size]

    def chunk(kind: bytes, body: bytes) -> bytes:
        return struct.pack(">I", len(body)) + kind + body + struct.pack(">I", zlib.crc32(kind + body))

    split = chunk(b"IDAT", pixels[: size // 2]) + chunk(b"ID#T", pixels[size // 2 :])
    return base64.b64encode(data[:start] + split + data[start + 12 + size :]).decode()


BAD_IMAGES = {
    "ppm-header": "UDYKMnA1IDE2CjI1NQo=",  # "P6\n2p5 16\n255\n"
    "dds-header": dds_header(),
    "png-broken-chunk": png_with_a_broken_second_chunk(),
    "gif": base64.b64encode(b"GIF89a....").decode(),
}


# ---- HTTP ---------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def echo_server():
    navigator = EchoNavigator(delay_s=0.05)
    with BackgroundHTTPServer(navigator, limits=ServerLimits(max_request_bytes=300_000)) as server:
        yield server, navigator


def test_http_round_trip_sends_navilas_eight_frames(echo_server):
    server, navigator = echo_server
    stored = frames(3, seed=1)
    with HTTPNavigator(server.url, image_format="png") as client:
        assert client.health()["status"] == "ok"
        action = client.act(Observation(stored, LEFT_30, 1.5))
    assert (action.kind, action.amount, action.raw_text) == (ActionKind.TURN_LEFT, 30, LEFT_30)
    seen = navigator.seen[-1]
    assert seen.instruction == LEFT_30 and seen.elapsed_s == 1.5
    assert len(seen.frames) == 8
    for got, sent in zip(seen.frames, select_frames(stored), strict=True):
        np.testing.assert_array_equal(got, sent)  # PNG is lossless


def test_http_jpeg_frames_arrive_close_to_the_originals(echo_server):
    server, navigator = echo_server
    frame = np.full((24, 32, 3), 120, dtype=np.uint8)
    with HTTPNavigator(server.url) as client:
        client.act(Observation((frame,), "stop", 0.0))
    assert np.abs(navigator.seen[-1].frames[-1].astype(int) - 120).max() <= 3


def test_http_concurrent_clients_are_batched_and_each_gets_its_answer(echo_server):
    server, navigator = echo_server
    texts = [f"The next action is move forward {cm} cm" for cm in (25, 50, 75)] * 4
    results: dict[int, NavAction] = {}

    def one(i: int) -> None:
        with HTTPNavigator(server.url) as client:
            results[i] = client.act(Observation(frames(2, seed=i), texts[i], 0.0))

    navigator.batches.clear()
    threads = [threading.Thread(target=one, args=(i,)) for i in range(len(texts))]
    for t in threads:
        t.start()
    for t in threads:
        t.join(timeout=30)
    assert [results[i].raw_text for i in range(len(texts))] == texts
    assert sum(navigator.batches) == len(texts)
    assert max(navigator.batches) > 1  # concurrent requests went through act_batch together


def test_http_client_act_batch_is_answered_in_one_server_batch(echo_server):
    server, navigator = echo_server
    observations = [Observation(frames(1, seed=i), t, 0.0) for i, t in enumerate(["stop", LEFT_30, "stop"])]
    navigator.batches.clear()
    with HTTPNavigator(server.url) as client:
        actions = client.act_batch(observations)
    assert [a.kind for a in actions] == [ActionKind.STOP, ActionKind.TURN_LEFT, ActionKind.STOP]
    assert max(navigator.batches) >= 2


def good_body(**overrides) -> dict:
    body = {"instruction": "stop", "frames": encode_frames(frames(8)), "elapsed_s": 0.0}
    body.update(overrides)
    return body


def with_elapsed(literal: str) -> bytes:
    """A good body whose elapsed_s is this JSON literal, written as is."""
    return json.dumps(good_body()).replace('"elapsed_s": 0.0', f'"elapsed_s": {literal}').encode()


@pytest.mark.parametrize(
    ("content", "status", "detail"),
    [
        (b"{not json", 400, "not JSON"),
        (json.dumps([1, 2]).encode(), 422, "JSON object"),
        (
            json.dumps({k: v for k, v in good_body().items() if k != "instruction"}).encode(),
            422,
            "instruction",
        ),
        (json.dumps(good_body(instruction="  ")).encode(), 422, "instruction"),
        (json.dumps(good_body(elapsed_s="soon")).encode(), 422, "elapsed_s"),
        (json.dumps({"instruction": "stop"}).encode(), 422, "frames: missing"),
        (json.dumps(good_body(frames=encode_frames(frames(3)))).encode(), 422, "expected 8 frames"),
        (json.dumps(good_body(frames="abc")).encode(), 422, "list of 8"),
        (
            json.dumps(good_body(frames=[*encode_frames(frames(7)), "@@not base64@@"])).encode(),
            422,
            "frames[7]",
        ),
        (
            json.dumps(good_body(frames=[base64.b64encode(b"GIF89a....").decode()] * 8)).encode(),
            422,
            "frames[0]",
        ),
        (json.dumps(good_body(frames=[png(4000, 8)] * 8)).encode(), 413, "px limit"),
        (json.dumps(good_body(padding="x" * 400_000)).encode(), 413, "byte limit"),
        (b'{"instruction": "stop", "x": ' + b"[" * 100_000 + b"]" * 100_000 + b"}", 422, "nests"),
        (with_elapsed("9" * 4000), 422, "4000 characters"),
        (with_elapsed("1e400"), 422, "out of range"),
        (with_elapsed("NaN"), 422, "NaN"),
        (with_elapsed("-1.5"), 422, "elapsed_s"),
        (with_elapsed("1e300"), 422, "elapsed_s"),
    ],
    ids=[
        "not-json",
        "not-object",
        "no-instruction",
        "blank-instruction",
        "bad-elapsed",
        "no-frames",
        "three-frames",
        "frames-not-list",
        "bad-base64",
        "not-an-image",
        "huge-image",
        "huge-body",
        "deep-nesting",
        "long-number",
        "float-overflow",
        "nan",
        "negative-elapsed",
        "huge-elapsed",
    ],
)
def test_http_malformed_requests_get_a_clear_4xx_and_the_server_stays_up(
    echo_server, content, status, detail
):
    server, _ = echo_server
    response = httpx.post(f"{server.url}/act", content=content, headers={"content-type": "application/json"})
    assert response.status_code == status
    assert detail in response.json()["detail"]
    assert httpx.post(f"{server.url}/act", json=good_body()).json()["kind"] == "stop"


def test_http_bearer_token():
    with BackgroundHTTPServer(EchoNavigator(), token="s3cret") as server:
        assert httpx.post(f"{server.url}/act", json=good_body()).status_code == 401
        wrong = {"Authorization": "Bearer guess"}
        assert httpx.post(f"{server.url}/act", json=good_body(), headers=wrong).status_code == 401
        with HTTPNavigator(server.url, token="s3cret") as client:
            assert client.act(Observation(frames(1), "stop", 0.0)).kind is ActionKind.STOP
        with HTTPNavigator(server.url, token="guess") as client, pytest.raises(NavigatorError, match="401"):
            client.act(Observation(frames(1), "stop", 0.0))


def test_binding_beyond_loopback_requires_a_token():
    check_binding("127.0.0.1", None)
    check_binding("localhost", None)
    check_binding("0.0.0.0", "token")
    with pytest.raises(ValueError, match="needs a bearer token"):
        check_binding("0.0.0.0", None)
    with pytest.raises(ValueError, match="needs a bearer token"):
        BackgroundHTTPServer(EchoNavigator(), host="0.0.0.0")


class CuttingNavigator(Navigator):
    """Cuts one instruction token per word past the tenth, as a navigator with a short context would."""

    def act(self, observation):
        return NavAction(
            ActionKind.STOP, instruction_tokens_dropped=max(0, len(observation.instruction.split()) - 10)
        )


def test_http_the_instruction_tokens_a_navigator_cut_reach_the_client():
    with BackgroundHTTPServer(CuttingNavigator()) as server, HTTPNavigator(server.url) as client:
        long, short = Observation(frames(1), "go " * 25, 0.0), Observation(frames(1), "stop", 0.0)
        assert [a.instruction_tokens_dropped for a in client.act_batch([long, short])] == [15, 0]


def test_http_an_answer_with_a_bad_cut_count_is_a_navigator_error(monkeypatch):
    monkeypatch.setattr(
        "vla_bridge.remote.http_server.action_json",
        lambda a, n=None: {"text": "stop", "instruction_tokens_dropped": -1},
    )
    refused = pytest.raises(NavigatorError, match="'instruction_tokens_dropped' is not a count: -1")
    with BackgroundHTTPServer(CuttingNavigator()) as server, HTTPNavigator(server.url) as client, refused:
        client.act(Observation(frames(1), "stop", 0.0))


def test_http_failing_navigator_is_a_500_then_the_server_still_answers():
    with BackgroundHTTPServer(FailingNavigator()) as server, HTTPNavigator(server.url) as client:
        with pytest.raises(NavigatorError, match="500.*CUDA out of memory"):
            client.act(Observation(frames(1), "stop", 0.0))
        assert client.health()["status"] == "ok"


def test_http_hanging_server_is_a_navigator_error_after_the_read_timeout():
    navigator = BlockingNavigator()
    with BackgroundHTTPServer(navigator) as server:
        client = HTTPNavigator(server.url, read_timeout_s=0.5, retries=2)
        started = time.monotonic()
        with pytest.raises(NavigatorError, match="timed out"):
            client.act(Observation(frames(1), "stop", 0.0))
        assert time.monotonic() - started < 0.5 * 3  # a read timeout is not retried
        navigator.release.set()
        client.close()


def test_http_nothing_listening_is_a_navigator_error_after_bounded_retries():
    client = HTTPNavigator(f"http://{HOST}:{free_port()}", retries=2, backoff_s=0.01)
    with client, pytest.raises(NavigatorError, match="after 3 attempts"):
        client.act(Observation(frames(1), "stop", 0.0))


# ---- a server killed while it is answering ------------------------------------------------------

_SLOW_SERVER = """
import sys, time
from vla_bridge.actions import parse_action
from vla_bridge.navigator import Navigator

class Slow(Navigator):
    def act(self, observation):
        print("acting", flush=True)
        time.sleep(60)
        return parse_action("stop")

if sys.argv[1] == "http":
    from vla_bridge.remote.http_server import BackgroundHTTPServer
    server = BackgroundHTTPServer(Slow())
else:
    from vla_bridge.remote.navila_tcp import NavilaTCPServer
    server = NavilaTCPServer(Slow(), port=0).start()
print("port", server.port, flush=True)
time.sleep(120)
"""


@pytest.mark.parametrize("protocol", ["http", "navila-tcp"])
def test_server_killed_mid_request_is_a_navigator_error_not_a_hang(protocol):
    proc = subprocess.Popen(
        [sys.executable, "-c", _SLOW_SERVER, protocol], stdout=subprocess.PIPE, text=True, bufsize=1
    )
    lines: queue.Queue[str] = queue.Queue()
    threading.Thread(target=lambda: [lines.put(line) for line in proc.stdout], daemon=True).start()
    try:
        port = int(lines.get(timeout=60).split()[1])
        if protocol == "http":
            client = HTTPNavigator(f"http://{HOST}:{port}", read_timeout_s=60, retries=1, backoff_s=0.05)
        else:
            client = NavilaTCPNavigator(HOST, port, read_timeout_s=60, retries=1, backoff_s=0.05)
        outcome: list[BaseException | NavAction] = []

        def ask() -> None:
            try:
                outcome.append(client.act(Observation(frames(2), "stop", 0.0)))
            except BaseException as exc:  # noqa: BLE001 - handed to the test thread
                outcome.append(exc)

        asker = threading.Thread(target=ask)
        asker.start()
        assert lines.get(timeout=30).strip() == "acting"  # the request is being answered
        proc.kill()
        asker.join(timeout=20)  # far less than the 60 s read timeout
        assert not asker.is_alive()
        assert isinstance(outcome[0], NavigatorError), outcome
    finally:
        proc.kill()
        proc.wait(timeout=10)


# ---- NaVILA-Bench's TCP protocol ----------------------------------------------------------------


@pytest.fixture(scope="module")
def tcp_server():
    navigator = EchoNavigator(delay_s=0.01)
    with NavilaTCPServer(navigator, port=0, limits=ServerLimits(max_request_bytes=300_000)) as server:
        yield server, navigator


def navila_bench_client(port: int, images: list[str], query: str, chunk: int | None = None) -> object:
    """What NaVILA-Bench's simulator does (scripts/navila_eval.py), optionally dribbling the request."""
    with socket.create_connection((HOST, port), timeout=10) as s:
        data = json.dumps({"images": images, "query": query}).encode()
        message = len(data).to_bytes(8, "big") + data
        step = chunk or len(message)
        for i in range(0, len(message), step):
            s.sendall(message[i : i + step])
        size = int.from_bytes(s.recv(8), "big")
        response = b""
        while len(response) < size:
            packet = s.recv(4096)
            if not packet:
                break
            response += packet
        return json.loads(response.decode())


def test_tcp_round_trip_with_our_client(tcp_server):
    server, navigator = tcp_server
    with NavilaTCPNavigator(HOST, server.port) as client:
        action = client.act(Observation(frames(12, seed=2), LEFT_30, 3.0))
    assert (action.kind, action.amount, action.raw_text) == (ActionKind.TURN_LEFT, 30, LEFT_30)
    assert len(navigator.seen[-1].frames) == 8
    assert navigator.seen[-1].instruction == LEFT_30


def test_tcp_speaks_navila_benchs_bytes_even_when_the_request_dribbles_in(tcp_server):
    server, _ = tcp_server
    images = [encode_frame(f) for f in frames(8)]  # JPEG, as NaVILA-Bench sends
    answer = navila_bench_client(server.port, images, "The next action is move forward 50 cm", chunk=997)
    assert answer == "The next action is move forward 50 cm"  # a JSON string, the model's text


def test_tcp_our_client_reads_a_navila_bench_answer_that_arrives_in_pieces():
    """A stand-in for NaVILA-Bench's vlm_server.py: one request per connection, answer in 3-byte pieces."""
    listener = socket.create_server((HOST, 0))
    port = listener.getsockname()[1]
    received: list[dict] = []

    def serve_once() -> None:
        conn, _ = listener.accept()
        with conn:
            received.append(json.loads(recv_message(conn, 10_000_000, time.monotonic() + 10)))
            answer = json.dumps("The next action is turn right 45 degrees").encode()
            message = len(answer).to_bytes(8, "big") + answer
            for i in range(0, len(message), 3):
                conn.sendall(message[i : i + 3])
                time.sleep(0.001)

    thread = threading.Thread(target=serve_once)
    thread.start()
    action = NavilaTCPNavigator(HOST, port).act(Observation(frames(1), "go right", 0.0))
    thread.join(timeout=10)
    listener.close()
    assert (action.kind, action.amount) == (ActionKind.TURN_RIGHT, 45)
    assert received[0]["query"] == "go right" and len(received[0]["images"]) == 8
    assert all(base64.b64decode(i)[:2] == b"\xff\xd8" for i in received[0]["images"])  # JPEG


def test_tcp_concurrent_clients(tcp_server):
    server, _ = tcp_server
    texts = [f"The next action is turn right {deg} degrees" for deg in (15, 30, 45)] * 3
    results: dict[int, NavAction] = {}

    def one(i: int) -> None:
        results[i] = NavilaTCPNavigator(HOST, server.port).act(Observation(frames(3, seed=i), texts[i], 0.0))

    threads = [threading.Thread(target=one, args=(i,)) for i in range(len(texts))]
    for t in threads:
        t.start()
    for t in threads:
        t.join(timeout=30)
    assert [results[i].raw_text for i in range(len(texts))] == texts


def test_tcp_malformed_requests_are_refused_and_the_server_stays_up(tcp_server):
    server, _ = tcp_server
    assert "expected 8 frames" in navila_bench_client(server.port, encode_frames(frames(2)), "stop")["error"]
    assert "query" in navila_bench_client(server.port, encode_frames(frames(8)), "")["error"]
    assert "frames[0]" in navila_bench_client(server.port, ["%%"] * 8, "stop")["error"]
    assert "px limit" in navila_bench_client(server.port, [png(3000, 4)] * 8, "stop")["error"]
    with socket.create_connection((HOST, server.port), timeout=10) as s:  # announces 1 TB
        s.sendall((1 << 40).to_bytes(8, "big"))
        assert "byte limit" in json.loads(recv_message(s, 10_000, time.monotonic() + 10))["error"]
    with socket.create_connection((HOST, server.port), timeout=10) as s:
        send_message(s, "not an object")
        assert "JSON object" in json.loads(recv_message(s, 10_000, time.monotonic() + 10))["error"]
    deep = b'{"query": "stop", "images": ' + b"[" * 100_000 + b"]" * 100_000 + b"}"
    with socket.create_connection((HOST, server.port), timeout=10) as s:  # answered, not dropped
        s.sendall(len(deep).to_bytes(8, "big") + deep)
        assert "nests" in json.loads(recv_message(s, 10_000, time.monotonic() + 10))["error"]
    with socket.create_connection((HOST, server.port), timeout=10) as s:  # a client that gives up half-way
        s.sendall((5000).to_bytes(8, "big") + b"{")
    assert navila_bench_client(server.port, encode_frames(frames(8)), "stop") == "stop"


def test_tcp_refusal_and_navigator_failure_reach_our_client_as_navigator_errors(tcp_server):
    server, _ = tcp_server
    client = NavilaTCPNavigator(HOST, server.port)
    with pytest.raises(NavigatorError, match="query: missing"):
        client.act(Observation(frames(1), "", 0.0))
    failing = NavilaTCPServer(FailingNavigator(), port=0)
    with failing, pytest.raises(NavigatorError, match="CUDA out of memory"):
        NavilaTCPNavigator(HOST, failing.port).act(Observation(frames(1), "stop", 0.0))


def test_tcp_hanging_server_is_a_navigator_error_after_the_read_timeout():
    navigator = BlockingNavigator()
    with NavilaTCPServer(navigator, port=0) as server:
        client = NavilaTCPNavigator(HOST, server.port, read_timeout_s=0.5, retries=2)
        started = time.monotonic()
        with pytest.raises(NavigatorError, match="no answer within 0.5 s"):
            client.act(Observation(frames(1), "stop", 0.0))
        assert time.monotonic() - started < 0.5 * 3
        navigator.release.set()


def test_tcp_nothing_listening_is_a_navigator_error_after_bounded_retries():
    client = NavilaTCPNavigator(HOST, free_port(), retries=2, backoff_s=0.01)
    with pytest.raises(NavigatorError, match="after 3 attempts"):
        client.act(Observation(frames(1), "stop", 0.0))


def test_tcp_server_refuses_unauthenticated_remote_binding():
    with pytest.raises(ValueError, match="no authentication"):
        NavilaTCPServer(EchoNavigator(), host="0.0.0.0", port=0)


# ---- what both protocols refuse -----------------------------------------------------------------


@pytest.mark.parametrize("image", BAD_IMAGES.values(), ids=BAD_IMAGES)
def test_bytes_that_are_no_jpeg_or_png_are_a_422_naming_the_frame_on_both_protocols(
    echo_server, tcp_server, image
):
    images = [*encode_frames(frames(7)), image]
    response = httpx.post(f"{echo_server[0].url}/act", json=good_body(frames=images))
    assert (response.status_code, response.json()["detail"]) == (422, "frames[7]: not a JPEG or PNG image")
    answer = navila_bench_client(tcp_server[0].port, images, "stop")
    assert answer == {"error": "frames[7]: not a JPEG or PNG image", "status": 422}


def test_an_instruction_over_the_limit_is_a_413_naming_field_and_limit_on_both_protocols(
    echo_server, tcp_server
):
    limit = ServerLimits().max_instruction_chars
    images = encode_frames(frames(8))
    url = f"{echo_server[0].url}/act"
    response = httpx.post(url, json=good_body(instruction="x" * (limit + 1)))
    assert response.status_code == 413
    expected = f"instruction: {limit + 1} characters exceed the {limit} character limit"
    assert response.json()["detail"] == expected
    answer = navila_bench_client(tcp_server[0].port, images, "x" * (limit + 1))
    assert answer["status"] == 413 and answer["error"].startswith(f"query: {limit + 1} characters")
    at_the_limit = "stop" + " " * (limit - 4)
    assert httpx.post(url, json=good_body(instruction=at_the_limit)).status_code == 200
    assert navila_bench_client(tcp_server[0].port, images, at_the_limit) == at_the_limit


class GatedEchoNavigator(EchoNavigator):
    """An echo navigator whose first batch waits at a gate, so that later queries queue behind it."""

    def __init__(self):
        super().__init__()
        self.busy, self.gate = threading.Event(), threading.Event()

    def act_batch(self, observations):
        self.busy.set()
        self.gate.wait(timeout=20)
        return super().act_batch(observations)


def raw_act(port: int, body: bytes, declared_bytes: int | None = None) -> socket.socket:
    """A connection that has sent a POST /act (declaring `declared_bytes`, the body's length by default)."""
    head = f"POST /act HTTP/1.1\r\nHost: {HOST}\r\nContent-Type: application/json\r\n"
    head += f"Content-Length: {len(body) if declared_bytes is None else declared_bytes}\r\n\r\n"
    s = socket.create_connection((HOST, port), timeout=10)
    s.sendall(head.encode() + body)
    return s


def test_http_a_query_whose_client_went_away_never_reaches_the_navigator():
    navigator = GatedEchoNavigator()
    with BackgroundHTTPServer(navigator) as server:
        url = f"{server.url}/act"

        def post(instruction: str) -> threading.Thread:
            body = good_body(instruction=instruction)
            thread = threading.Thread(target=lambda: httpx.post(url, json=body, timeout=30))
            thread.start()
            return thread

        first = post("first")
        assert navigator.busy.wait(timeout=10)  # the navigator is answering "first"
        abandoned = raw_act(server.port, json.dumps(good_body(instruction="abandoned")).encode())
        time.sleep(0.3)  # queued behind "first"
        abandoned.close()
        time.sleep(0.2)  # the server sees the disconnect
        later = post("later")
        time.sleep(0.2)  # queued too
        navigator.gate.set()
        first.join(timeout=30)
        later.join(timeout=30)
    assert [o.instruction for o in navigator.seen] == ["first", "later"]


def test_http_a_client_gone_mid_body_is_no_error_in_the_servers_log():
    records: list[logging.LogRecord] = []
    handler = logging.Handler()
    handler.emit = records.append
    with BackgroundHTTPServer(EchoNavigator()) as server:
        logging.getLogger("uvicorn.error").addHandler(handler)
        try:
            raw_act(server.port, b'{"instruction": "stop", "fra', declared_bytes=10_000).close()
            time.sleep(0.2)
            assert httpx.post(f"{server.url}/act", json=good_body()).json()["kind"] == "stop"
        finally:
            logging.getLogger("uvicorn.error").removeHandler(handler)
    assert [r.getMessage() for r in records if r.levelno >= logging.WARNING] == []


def test_tcp_connections_over_the_cap_are_closed_on_arrival_and_the_server_then_answers():
    limits = ServerLimits(max_connections=2)
    with NavilaTCPServer(EchoNavigator(), port=0, limits=limits, io_timeout_s=10) as server:
        stalled = [socket.create_connection((HOST, server.port), timeout=5) for _ in range(2)]
        for _ in range(3):
            with socket.create_connection((HOST, server.port), timeout=5) as over:
                started = time.monotonic()
                with contextlib.suppress(ConnectionResetError):  # closed: an end of file or a reset
                    assert over.recv(1) == b""
                assert time.monotonic() - started < 1.0
        for s in stalled:
            s.close()
        client = NavilaTCPNavigator(HOST, server.port, retries=5, backoff_s=0.05)
        assert client.act(Observation(frames(1), "stop", 0.0)).kind is ActionKind.STOP


def test_http_requests_over_the_connection_cap_get_503_and_the_server_then_answers():
    limits = ServerLimits(max_connections=2)
    with BackgroundHTTPServer(EchoNavigator(), limits=limits) as server:
        stalled = socket.create_connection((HOST, server.port), timeout=5)
        with httpx.Client() as client:  # the cap's second connection is served
            assert client.post(f"{server.url}/act", json=good_body()).json()["kind"] == "stop"
        more = socket.create_connection((HOST, server.port), timeout=5)
        time.sleep(0.1)  # the server has taken both idle connections
        with httpx.Client() as client:
            assert client.post(f"{server.url}/act", json=good_body()).status_code == 503
        stalled.close()
        more.close()
        time.sleep(0.1)
        assert httpx.post(f"{server.url}/act", json=good_body()).json()["kind"] == "stop"


@pytest.mark.parametrize("protocol", ["http", "navila-tcp"])
def test_serve_puts_a_spec_behind_either_protocol(protocol):
    port = free_port()
    code = f"from vla_bridge import serve; serve('forward:50', port={port}, protocol={protocol!r})"
    proc = subprocess.Popen([sys.executable, "-c", code], stderr=subprocess.PIPE, text=True)
    try:
        assert "serving forward:50" in proc.stderr.readline()
        if protocol == "http":
            client = HTTPNavigator(f"http://{HOST}:{port}", retries=5, backoff_s=0.1)
        else:
            client = NavilaTCPNavigator(HOST, port, retries=5, backoff_s=0.1)
        action = client.act(Observation(frames(1), "walk", 0.0))
        assert (action.kind, action.amount) == (ActionKind.FORWARD, 50)
    finally:
        proc.kill()
        proc.wait(timeout=10)


def _json_values():
    from hypothesis import strategies as st

    scalars = st.none() | st.booleans() | st.integers() | st.floats() | st.text(max_size=20)
    return st.recursive(
        scalars,
        lambda inner: st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=8), inner, max_size=4),
        max_leaves=30,
    )


def test_any_body_is_an_observation_or_a_request_error_never_another_exception():
    """Both servers' parsers, on arbitrary bytes and on arbitrary JSON: a 4xx or an observation."""
    from hypothesis import given, settings
    from hypothesis import strategies as st

    from vla_bridge.remote.http_server import parse_request
    from vla_bridge.remote.navila_tcp import parse_navila_request
    from vla_bridge.remote.wire import RequestError

    limits = ServerLimits()
    keys = st.sampled_from(["instruction", "query", "frames", "images", "elapsed_s"])
    bodies = (
        st.binary(max_size=200)
        | _json_values().map(lambda v: json.dumps(v).encode())
        | st.dictionaries(keys, _json_values(), max_size=5).map(lambda v: json.dumps(v).encode())
    )

    @settings(max_examples=150, deadline=None, database=None, derandomize=True)
    @given(bodies)
    def check(body):
        for parse in (parse_request, parse_navila_request):
            try:
                parse(body, limits)
            except RequestError as exc:
                assert 400 <= exc.status < 500

    check()


@pytest.mark.parametrize(
    "value",
    [
        {"a": "[[[{{{", "b": [["]]]"]]},
        {"a": 'quote " and [', "b": "backslash \\ then [", "c": [{"d": '\\"[[\\\\'}]},
        [[[[[]]]], "}}}}"],
        "no brackets at all",
        {"frames": ["\\/[" * 50] * 3, "x": [1.5e3, -2, {"y": None}]},
    ],
)
def test_json_depth_counts_only_brackets_outside_strings(value):
    from vla_bridge.remote.validate import json_depth

    def depth(v):
        if isinstance(v, dict):
            return 1 + max((depth(x) for x in v.values()), default=0)
        if isinstance(v, list):
            return 1 + max((depth(x) for x in v), default=0)
        return 0

    assert json_depth(json.dumps(value).encode()) == depth(value)


# ---- RxR's text, byte for byte ------------------------------------------------------------------

_LONG_HINDI = ("बाएँ मुड़ें और गलियारे से होते हुए आगे बढ़ें " * 100)[:4000]


@pytest.mark.parametrize("protocol", ["http", "navila-tcp"])
def test_hindi_telugu_and_a_4000_character_instruction_reach_the_served_navigator_byte_for_byte(
    protocol, echo_server, tcp_server
):
    from tests.rxr_fixtures import HINDI, TELUGU

    server, navigator = echo_server if protocol == "http" else tcp_server
    client = HTTPNavigator(server.url) if protocol == "http" else NavilaTCPNavigator(HOST, server.port)
    sent = [HINDI, TELUGU, _LONG_HINDI]
    with client:
        for text in sent:
            client.act(Observation(frames(2), text, 1.0))
    received = [o.instruction for o in navigator.seen[-len(sent) :]]
    assert [t.encode("utf-8") for t in received] == [t.encode("utf-8") for t in sent]
    assert len(received[2]) == 4000
