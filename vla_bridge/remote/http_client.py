"""A navigator that asks our HTTP server (`vla_bridge.remote.http_server`)."""

from __future__ import annotations

from collections.abc import Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import replace

import httpx

from vla_bridge.actions import NavAction, parse_action
from vla_bridge.errors import NavigatorError, NavigatorUnreachable
from vla_bridge.history import select_frames
from vla_bridge.navigator import Navigator
from vla_bridge.observation import Observation
from vla_bridge.remote.retry import call_with_retries
from vla_bridge.remote.wire import encode_frames

#: transport failures worth one more try (a restarting server, a dropped connection); a read timeout is
#: not among them: a server that hung once will hang again, and the episode must not wait twice
_RETRY_ON = (httpx.ConnectError, httpx.RemoteProtocolError, httpx.ReadError, httpx.WriteError)
MAX_PARALLEL_REQUESTS = 16


class HTTPNavigator(Navigator):
    def __init__(
        self,
        url: str,
        token: str | None = None,
        connect_timeout_s: float = 5.0,
        read_timeout_s: float = 60.0,
        retries: int = 2,
        backoff_s: float = 0.2,
        image_format: str = "jpeg",
    ):
        self.url = url.rstrip("/")
        self.retries, self.backoff_s, self.image_format = retries, backoff_s, image_format
        headers = {"Authorization": f"Bearer {token}"} if token else {}
        timeout = httpx.Timeout(read_timeout_s, connect=connect_timeout_s)
        limits = httpx.Limits(max_connections=MAX_PARALLEL_REQUESTS)
        self._client = httpx.Client(timeout=timeout, headers=headers, limits=limits)

    def health(self) -> dict:
        return self._json(lambda: self._client.get(f"{self.url}/health"), "GET /health")

    def act(self, observation: Observation) -> NavAction:
        payload = {
            "instruction": observation.instruction,
            "frames": encode_frames(select_frames(observation.frames), self.image_format),
            "elapsed_s": observation.elapsed_s,
        }
        answer = self._json(lambda: self._client.post(f"{self.url}/act", json=payload), "POST /act")
        text = answer.get("text")
        if not isinstance(text, str):
            raise NavigatorError(f"{self.url}: answer without a 'text' string: {answer!r}")
        dropped = answer.get("instruction_tokens_dropped", 0)  # servers of NaVILA-Bench's shape send none
        if not isinstance(dropped, int) or isinstance(dropped, bool) or dropped < 0:
            raise NavigatorError(f"{self.url}: 'instruction_tokens_dropped' is not a count: {dropped!r}")
        return replace(parse_action(text), instruction_tokens_dropped=dropped)

    def act_batch(self, observations: Sequence[Observation]) -> list[NavAction]:
        """Sent concurrently, so that the server answers them in one batch."""
        if len(observations) <= 1:
            return [self.act(o) for o in observations]
        with ThreadPoolExecutor(min(len(observations), MAX_PARALLEL_REQUESTS)) as pool:
            return list(pool.map(self.act, observations))

    def _json(self, send, what: str) -> dict:
        try:
            response = call_with_retries(send, _RETRY_ON, self.retries, self.backoff_s, f"{self.url} {what}")
        except httpx.TimeoutException as exc:
            raise NavigatorUnreachable(f"{self.url} {what}: timed out ({type(exc).__name__})") from exc
        except httpx.TransportError as exc:
            raise NavigatorUnreachable(f"{self.url} {what}: {exc!r}") from exc
        except httpx.HTTPError as exc:
            raise NavigatorError(f"{self.url} {what}: {exc!r}") from exc
        if response.status_code != 200:
            try:
                detail = response.json().get("detail", response.text)
            except ValueError:
                detail = response.text
            raise NavigatorError(f"{self.url} {what}: HTTP {response.status_code}: {detail}")
        try:
            return response.json()
        except ValueError as exc:
            raise NavigatorError(f"{self.url} {what}: answer is not JSON") from exc

    def close(self) -> None:
        self._client.close()
