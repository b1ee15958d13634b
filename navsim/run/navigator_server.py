"""One navigator process per variant, shared by all simulation workers of a batch run.

With ``navigator_server`` other than ``off``, the runner starts, for each variant, a process that builds the
variant (compressed once, cached in the run folder as without a server) and serves it with
`vla_bridge.remote.http_server` on loopback, where concurrent queries of the workers are answered in one
``act_batch``. On the CPU the variants are served in turn; on GPUs as `navsim.run.devices` plans them, a
round of servers at once, each on its GPU (the only one its process sees). Workers get an HTTP navigator
(lossless PNG frames, so the model sees what it would see in-process). A process is stopped with its
round's episodes, on error and Ctrl-C too; if the run is killed outright it sees its stdin close and
exits, so it never outlives the run.

    python -m navsim.run.navigator_server CONFIG_JSON   (started by the runner; prints {"port": N} when ready)
"""

from __future__ import annotations

import contextlib
import itertools
import json
import os
import subprocess
import sys
from collections.abc import Callable, Iterator, Sequence
from dataclasses import asdict, dataclass, replace
from pathlib import Path

from locomotion.config import HEAD_CAM_HFOV_DEG
from navsim.run.devices import Slot
from navsim.run.results import file_stem

SERVER_MODES = ("off", "auto", "cpu", "cuda")
OFF = "off"
LOGS_DIR = "navigator_servers"
#: navigators that read the simulator's privileged state or already are a remote server
_UNSERVABLE = ("oracle", "teacher")
_REMOTE = ("http://", "https://", "navila-tcp://")
#: a query may wait for a batch of every worker's queries ahead of it (a large model on a CPU is slow)
READ_TIMEOUT_S = 600.0
_STOP_GRACE_S = 10.0
_LOG_TAIL_CHARS = 2000


class NavigatorServerError(RuntimeError):
    """A variant's server ended before serving (the model did not load or build, the GPU ran out of memory):
    the message names its log and ends with its tail, which says why; the command prints it without our
    traceback."""


@dataclass(frozen=True)
class ServerConfig:
    """What one variant's navigator process needs; JSON on its command line."""

    navigator: str
    variant: str
    cache_dir: str  # the run folder's variants cache
    frame_size_px: int
    device: str  # auto | cpu | cuda
    max_batch: int
    hfov_deg: float = HEAD_CAM_HFOV_DEG
    visible_devices: str | None = None  # the process's CUDA_VISIBLE_DEVICES (its GPU); None: inherited


def check_server_mode(mode: str, navigator: str, backend: str) -> None:
    """ValueError, naming the problem, for a server mode that cannot work with this run."""
    if mode not in SERVER_MODES:
        raise ValueError(f"navigator_server must be one of {', '.join(SERVER_MODES)}, got {mode!r}")
    if mode == OFF:
        return
    if backend != "local":
        raise ValueError(
            f"navigator_server {mode!r} serves on loopback, so it needs backend local, not {backend!r}"
        )
    spec = navigator.strip()
    if spec in _UNSERVABLE:
        raise ValueError(
            f"navigator {spec!r} reads privileged state: it cannot be served (navigator_server off)"
        )
    if spec.startswith(_REMOTE):
        raise ValueError(f"navigator {spec!r} is already a server: use navigator_server off")


def _resolve_device(device: str, navigator: str) -> dict:
    """The navigator's device option: only model navigators (hf:PATH, reference, shaped:NAME) take one."""
    from vla_bridge.specs import MODEL_KINDS, spec_kind

    if spec_kind(navigator) not in MODEL_KINDS:
        return {}
    if device == "auto":
        import torch

        device = "cuda" if torch.cuda.is_available() else "cpu"
    return {"device": device}


def _serve(config: ServerConfig) -> None:
    """Build the variant as a worker would (cached weights installed on the dense model), serve it on
    loopback, print the port, and serve until stdin closes."""
    from navsim.run.variants import load_navigator, prepare_variants
    from vla_bridge.remote.http_server import BackgroundHTTPServer, ServerLimits

    options = _resolve_device(config.device, config.navigator)
    weights = prepare_variants(
        config.navigator,
        (config.variant,),
        Path(config.cache_dir),
        config.frame_size_px,
        config.hfov_deg,
        **options,
    )
    navigator = load_navigator(config.navigator, weights[config.variant], **options)
    try:
        # max_batch is the run's worker count: a connection each, however many workers a run has
        limits = ServerLimits(
            max_batch=config.max_batch,
            max_connections=max(ServerLimits.max_connections, config.max_batch),
        )
        with BackgroundHTTPServer(navigator, limits=limits) as server:
            print(json.dumps({"port": server.port}), flush=True)
            sys.stdin.read()  # returns when the runner closes the pipe or dies
    finally:
        navigator.close()


class NavigatorServer:
    """The process serving one variant; a context manager that stops it however the block ends."""

    def __init__(self, config: ServerConfig, log_path: Path):
        self.config = config
        self.log_path = log_path
        self.url: str | None = None
        self._process: subprocess.Popen | None = None

    def __enter__(self) -> NavigatorServer:
        self.start()
        self.wait_ready()
        return self

    def start(self) -> None:
        """Start the process, which builds its variant meanwhile (servers of a round build together)."""
        env = dict(os.environ)
        if self.config.visible_devices is not None:
            env["CUDA_VISIBLE_DEVICES"] = self.config.visible_devices
        self.log_path.parent.mkdir(parents=True, exist_ok=True)
        with open(self.log_path, "ab") as log:
            self._process = subprocess.Popen(
                [sys.executable, "-m", "navsim.run.navigator_server", json.dumps(asdict(self.config))],
                stdin=subprocess.PIPE,
                stdout=subprocess.PIPE,
                stderr=log,
                text=True,
                env=env,
                start_new_session=True,  # Ctrl-C reaches the runner, which stops this process
            )

    def wait_ready(self) -> None:
        """Wait for the process to serve; NavigatorServerError, naming its log, if it ends first."""
        try:
            line = self._process.stdout.readline()  # EOF if it fails while building
            if not line:
                raise NavigatorServerError(
                    f"navigator server for variant {self.config.variant!r} exited with code "
                    f"{self._process.wait()} before serving; {self.log_path} ends:\n{self._log_tail()}"
                )
            self.url = f"http://127.0.0.1:{json.loads(line)['port']}"
        except BaseException:
            self.stop()
            raise

    def __exit__(self, *exc_info: object) -> None:
        self.stop()

    @property
    def pid(self) -> int | None:
        return None if self._process is None else self._process.pid

    def health(self) -> dict:
        import httpx

        return httpx.get(f"{self.url}/health", timeout=5.0).json()

    def stop(self) -> None:
        """Close its stdin (a serving process exits on its own), then terminate, then kill: no process is
        left, also when a second Ctrl-C cuts the wait short. One still building reads no stdin, so it is
        terminated at once."""
        process = self._process
        if process is None or process.poll() is not None:
            return
        with contextlib.suppress(OSError):
            process.stdin.close()
        steps = (process.terminate, process.kill)
        try:
            for finish in steps if self.url is None else (lambda: None, *steps):
                finish()
                try:
                    process.wait(timeout=_STOP_GRACE_S)
                    break
                except subprocess.TimeoutExpired:
                    continue
        except BaseException:
            process.kill()
            process.wait()
            raise
        finally:
            with contextlib.suppress(OSError):
                process.stdout.close()

    def _log_tail(self) -> str:
        try:
            return self.log_path.read_text(errors="replace")[-_LOG_TAIL_CHARS:]
        except OSError:
            return "(no log)"


def log_path(run_dir: Path, variant: str) -> Path:
    return run_dir / LOGS_DIR / f"{file_stem(variant)}.log"


def served_navigator(url: str):
    """A worker's navigator for a run's server: PNG frames (lossless), a read timeout for long queues."""
    from vla_bridge.remote.http_client import HTTPNavigator

    return HTTPNavigator(url, image_format="png", read_timeout_s=READ_TIMEOUT_S)


def run_with_servers(
    tasks: Sequence,
    *,
    base: ServerConfig,
    plan: Sequence[Sequence[Slot]],
    run_dir: Path,
    run_group: Callable[[list], Iterator[dict]],
    should_stop: Callable[[], bool],
) -> Iterator[dict]:
    """Round by round of `plan`, the servers of the round's variants that have tasks up together, then
    their tasks, pointed at them and interleaved so that every server has work, run by `run_group`; the
    records are yielded as they come. The round's servers stop when its tasks are done."""
    by_variant: dict[str, list] = {}
    for task in tasks:
        by_variant.setdefault(task.variant, []).append(task)
    for servers in plan:
        slots = [s for s in servers if s.variant in by_variant]
        if not slots:
            continue
        if should_stop():
            return
        with contextlib.ExitStack() as stack:
            up = []
            for slot in slots:
                config = replace(
                    base, variant=slot.variant, device=slot.device, visible_devices=slot.visible_devices
                )
                up.append(NavigatorServer(config, log_path(run_dir, slot.variant)))
                stack.callback(up[-1].stop)
                up[-1].start()
            for server in up:
                server.wait_ready()
            groups = [[replace(t, navigator_url=s.url) for t in by_variant[s.config.variant]] for s in up]
            yield from run_group(interleaved(groups))


def interleaved(groups: Sequence[Sequence]) -> list:
    """The groups' items taken in turn, one of each group, until all are taken."""
    rounds = itertools.zip_longest(*groups)
    return [item for items in rounds for item in items if item is not None]


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    from locomotion.gl import configure_gl

    configure_gl()  # before mujoco loads: calibration renders views

    _serve(ServerConfig(**json.loads(argv[0])))
    return 0


if __name__ == "__main__":
    sys.exit(main())
