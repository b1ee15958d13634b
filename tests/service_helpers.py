"""A real `navsim serve` process on a free loopback port, for the service tests."""

from __future__ import annotations

import contextlib
import os
import signal
import subprocess
import sys
import time

import httpx

from tests.ports import free_port

#: for a service whose tests submit no model navigator: it then imports no PyTorch at its start (its
#: warm checks, seconds of CPU a service)
NO_MODELS = ("--navigators", "oracle,forward,random")


class Service:
    def __init__(self, runs_dir, *args: str, token: str | None = None, log=None):
        self.log = log  # a file for the server's output, for tests that read it (else the terminal)
        self.port = free_port()
        self.url = f"http://127.0.0.1:{self.port}"
        self.args = ["serve", "--runs-dir", str(runs_dir), "--port", str(self.port), *args]
        self.headers = {"Authorization": f"Bearer {token}"} if token else {}
        self.process: subprocess.Popen | None = None

    def start(self, timeout_s: float = 60.0) -> Service:
        env = {**os.environ, "PYTHONUNBUFFERED": "1"}
        out = open(self.log, "ab") if self.log else None  # noqa: SIM115 - the child holds it
        self.process = subprocess.Popen(
            [sys.executable, "-m", "navsim", *self.args], env=env, stdout=out, stderr=subprocess.STDOUT
        )
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if self.process.poll() is not None:
                raise RuntimeError(f"navsim serve exited with {self.process.returncode}")
            with contextlib.suppress(httpx.HTTPError):
                if httpx.get(f"{self.url}/health", timeout=1).status_code == 200:
                    return self
            time.sleep(0.2)
        raise TimeoutError("navsim serve did not answer /health")

    def client(self) -> httpx.Client:
        return httpx.Client(base_url=self.url, headers=self.headers, timeout=30)

    def kill(self) -> None:
        """SIGKILL: what a crash or an OOM kill does."""
        if self.process and self.process.poll() is None:
            self.process.send_signal(signal.SIGKILL)
            self.process.wait(timeout=30)

    def stop(self) -> None:
        if self.process and self.process.poll() is None:
            self.process.send_signal(signal.SIGINT)
            try:
                self.process.wait(timeout=120)
            except subprocess.TimeoutExpired:
                self.kill()

    def wait_for(self, run_id: str, predicate, timeout_s: float = 600.0, poll_s: float = 0.5) -> dict:
        deadline = time.monotonic() + timeout_s
        with self.client() as c:
            while time.monotonic() < deadline:
                body = c.get(f"/runs/{run_id}").json()
                if predicate(body):
                    return body
                time.sleep(poll_s)
        raise TimeoutError(f"run {run_id}: condition not met; last state {body}")
