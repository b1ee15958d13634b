"""Serve any navigator over HTTP/JSON, batching concurrent requests into one ``act_batch``.

``POST /act`` takes ``{"instruction": str, "frames": [8 base64 JPEG/PNG], "elapsed_s": float}`` (the 8
frames already chosen by NaVILA's history rule, current last) and answers ``{"text", "kind", "amount",
"parsed", "instruction_tokens_dropped", "batch_size"}``; ``GET /health`` answers ``{"status": "ok",
...}``. Malformed requests get a 4xx whose ``detail`` names the field; a failing navigator gets a 500;
neither stops the server. A request whose client disconnects before its answer is dropped and, if still
queued, never computed.
"""

from __future__ import annotations

import asyncio
import hmac
import ipaddress
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from contextlib import asynccontextmanager
from dataclasses import dataclass

import uvicorn
from fastapi import FastAPI, Request
from fastapi.responses import JSONResponse, Response
from starlette.requests import ClientDisconnect

from vla_bridge.actions import NavAction
from vla_bridge.history import NUM_FRAMES
from vla_bridge.navigator import Navigator
from vla_bridge.observation import Observation
from vla_bridge.remote.wire import (
    MAX_FRAME_SIDE_PX,
    RequestError,
    answer_text,
    request_frames,
    request_instruction,
    request_json,
)

LOOPBACK_HOST = "127.0.0.1"
#: the status of a request whose client went away before its answer (nginx's "client closed request")
CLIENT_GONE = 499
#: the longest episode time a request may state (a year: far beyond any episode, far inside float range)
MAX_ELAPSED_S = 3.2e7


@dataclass(frozen=True)
class ServerLimits:
    #: 8 JPEG frames of 640 x 480 are ~0.5 MB; 16 MiB leaves room for PNG and larger cameras
    max_request_bytes: int = 16 * 1024 * 1024
    max_frame_side_px: int = MAX_FRAME_SIDE_PX
    #: built-in instructions are 76 to 439 characters, R2R's average 29 words (Anderson et al., 2018);
    #: 4096, nine times the longest, bounds how long one query holds the navigator thread
    max_instruction_chars: int = 4096
    #: requests arriving within this window of the first are answered in one act_batch
    batch_window_s: float = 0.005
    max_batch: int = 8
    #: connections open at once: NaVILA TCP closes further ones on arrival (a thread each, ~1 MB), HTTP
    #: answers their requests 503
    max_connections: int = 64


def is_loopback(host: str) -> bool:
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def check_binding(host: str, token: str | None) -> None:
    """A server reachable from other machines must demand a bearer token."""
    if not is_loopback(host) and not token:
        raise ValueError(f"binding to {host!r} (not loopback) needs a bearer token (--token)")


def action_json(action: NavAction, batch_size: int | None = None) -> dict:
    """What a navigator answered, as the servers send it: the model's own text when it has one."""
    out = {
        "text": answer_text(action),
        "kind": action.kind.value,
        "amount": action.amount,
        "parsed": action.parsed,
        "instruction_tokens_dropped": action.instruction_tokens_dropped,
    }
    if batch_size is not None:
        out["batch_size"] = batch_size
    return out


class Batcher:
    """Collects concurrent observations for up to ``window_s`` (and ``max_batch``), runs them through
    ``act_batch`` on one worker thread (navigators need not be thread-safe), hands each caller its action."""

    def __init__(self, navigator: Navigator, window_s: float, max_batch: int):
        self.navigator, self.window_s, self.max_batch = navigator, window_s, max_batch
        self._queue: asyncio.Queue | None = None
        self._task: asyncio.Task | None = None
        self._worker = ThreadPoolExecutor(max_workers=1, thread_name_prefix="navigator")
        self.queries = self.batches = 0  # answered through act_batch: how well concurrent callers batch

    async def start(self) -> None:
        self._queue = asyncio.Queue()
        self._task = asyncio.create_task(self._run())

    async def stop(self) -> None:
        if self._task is not None:
            self._task.cancel()
        self._worker.shutdown(wait=False, cancel_futures=True)

    async def submit(self, observation: Observation) -> tuple[NavAction, int]:
        future = asyncio.get_running_loop().create_future()
        await self._queue.put((observation, future))
        return await future

    async def _collect(self) -> list:
        loop = asyncio.get_running_loop()
        batch = [await self._queue.get()]
        deadline = loop.time() + self.window_s
        while len(batch) < self.max_batch:
            remaining = deadline - loop.time()
            if remaining <= 0:
                break
            try:
                batch.append(await asyncio.wait_for(self._queue.get(), remaining))
            except TimeoutError:
                break
        return [(o, f) for o, f in batch if not f.done()]  # callers that gave up are skipped

    async def _run(self) -> None:
        loop = asyncio.get_running_loop()
        while True:
            batch = await self._collect()
            if not batch:
                continue
            observations = [o for o, _ in batch]
            try:
                actions = await loop.run_in_executor(self._worker, self.navigator.act_batch, observations)
                if len(actions) != len(batch):
                    raise RuntimeError(f"act_batch returned {len(actions)} actions for {len(batch)}")
            except Exception as exc:  # the navigator's failure is each caller's 500, never the server's end
                for _, future in batch:
                    if not future.done():
                        future.set_exception(exc)
                continue
            self.queries, self.batches = self.queries + len(batch), self.batches + 1
            for (_, future), action in zip(batch, actions, strict=True):
                if not future.done():
                    future.set_result((action, len(batch)))


async def _read_body(request: Request, limit: int) -> bytes:
    declared = request.headers.get("content-length")
    if declared is not None and declared.isdigit() and int(declared) > limit:
        raise RequestError(413, f"request body of {declared} bytes exceeds the {limit} byte limit")
    body = bytearray()
    async for chunk in request.stream():
        body += chunk
        if len(body) > limit:
            raise RequestError(413, f"request body exceeds the {limit} byte limit")
    return bytes(body)


async def _client_gone(request: Request) -> None:
    """Returns once the client has disconnected: after the body, the ASGI server's next message is that."""
    while (await request.receive())["type"] != "http.disconnect":
        pass


async def _answer_unless_gone(batcher: Batcher, observation: Observation, request: Request):
    """The batcher's answer, or None if the client went away first; its query is then cancelled, so a
    batch not yet collected skips it rather than spending the navigator's time on nobody."""
    query = asyncio.ensure_future(batcher.submit(observation))
    gone = asyncio.ensure_future(_client_gone(request))
    done, _ = await asyncio.wait({query, gone}, return_when=asyncio.FIRST_COMPLETED)
    gone.cancel()
    if query not in done:
        query.cancel()
        return None
    return query.result()


def parse_request(body: bytes, limits: ServerLimits) -> Observation:
    """The request body as an Observation; RequestError (4xx) naming the bad field otherwise."""
    payload = request_json(body)
    instruction = request_instruction(payload, "instruction", limits.max_instruction_chars)
    elapsed_s = payload.get("elapsed_s", 0.0)
    if isinstance(elapsed_s, bool) or not isinstance(elapsed_s, int | float):
        raise RequestError(422, "elapsed_s: must be a number of seconds")
    if not 0.0 <= elapsed_s <= MAX_ELAPSED_S:
        raise RequestError(422, f"elapsed_s: {elapsed_s} is outside 0 to {MAX_ELAPSED_S:g} s")
    if "frames" not in payload:
        raise RequestError(422, "frames: missing")
    frames = request_frames(payload["frames"], NUM_FRAMES, limits.max_frame_side_px)
    return Observation(frames=frames, instruction=instruction, elapsed_s=float(elapsed_s))


def build_app(navigator: Navigator, token: str | None = None, limits: ServerLimits | None = None) -> FastAPI:
    limits = limits or ServerLimits()
    batcher = Batcher(navigator, limits.batch_window_s, limits.max_batch)

    @asynccontextmanager
    async def lifespan(app: FastAPI):
        await batcher.start()
        yield
        await batcher.stop()

    app = FastAPI(title="legnav navigator", lifespan=lifespan)

    def authorised(request: Request) -> bool:
        if not token:
            return True
        header = request.headers.get("authorization", "")
        return hmac.compare_digest(header.encode(), f"Bearer {token}".encode())

    @app.get("/health")
    async def health() -> dict:
        return {
            "status": "ok",
            "navigator": type(navigator).__name__,
            "frames": NUM_FRAMES,
            "queries": batcher.queries,
            "batches": batcher.batches,
        }

    @app.post("/act")
    async def act(request: Request):
        if not authorised(request):
            return JSONResponse({"detail": "missing or wrong bearer token"}, status_code=401)
        try:
            observation = parse_request(await _read_body(request, limits.max_request_bytes), limits)
        except RequestError as exc:
            return JSONResponse({"detail": exc.detail}, status_code=exc.status)
        except ClientDisconnect:  # gone mid-body: nobody to answer, nothing wrong with the server
            return Response(status_code=CLIENT_GONE)
        try:
            answer = await _answer_unless_gone(batcher, observation, request)
        except Exception as exc:
            return JSONResponse({"detail": f"navigator failed: {exc!r}"}, status_code=500)
        if answer is None:
            return Response(status_code=CLIENT_GONE)
        action, batch_size = answer
        return action_json(action, batch_size)

    return app


def run_http_server(
    navigator: Navigator,
    host: str = LOOPBACK_HOST,
    port: int = 8765,
    token: str | None = None,
    limits: ServerLimits | None = None,
) -> None:
    """Serve until interrupted."""
    check_binding(host, token)
    uvicorn.Server(_uvicorn_config(navigator, host, port, token, limits)).run()


def uvicorn_concurrency(max_connections: int) -> int:
    """uvicorn's `limit_concurrency` that lets `max_connections` be open: it counts the arriving one too."""
    return max_connections + 1


def _uvicorn_config(
    navigator: Navigator, host: str, port: int, token: str | None, limits: ServerLimits | None
) -> uvicorn.Config:
    limits = limits or ServerLimits()
    return uvicorn.Config(
        build_app(navigator, token, limits),
        host=host,
        port=port,
        log_level="warning",
        limit_concurrency=uvicorn_concurrency(limits.max_connections),
    )


class BackgroundHTTPServer:
    """A server on a thread (tests, notebooks, one-machine runs); port 0 picks a free port."""

    def __init__(
        self,
        navigator: Navigator,
        host: str = LOOPBACK_HOST,
        port: int = 0,
        token: str | None = None,
        limits: ServerLimits | None = None,
        start_timeout_s: float = 10.0,
    ):
        check_binding(host, token)
        self._server = uvicorn.Server(_uvicorn_config(navigator, host, port, token, limits))
        self._thread = threading.Thread(target=self._server.run, name="http-navigator", daemon=True)
        self._thread.start()
        deadline = time.monotonic() + start_timeout_s
        while not self._server.started:
            if not self._thread.is_alive() or time.monotonic() > deadline:
                raise RuntimeError(f"HTTP navigator server did not start on {host}:{port}")
            time.sleep(0.01)
        self.host = host
        self.port = self._server.servers[0].sockets[0].getsockname()[1]

    @property
    def url(self) -> str:
        return f"http://{self.host}:{self.port}"

    def stop(self) -> None:
        self._server.should_exit = True
        self._thread.join(timeout=5.0)

    def __enter__(self) -> BackgroundHTTPServer:
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.stop()
