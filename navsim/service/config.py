"""What the service allows: which navigators and datasets a run may name, how many jobs and workers run at
once, and the limits on requests. A spec can never reach a file or host the operator did not list."""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path

from scenes.errors import InputError

DEFAULT_PORT = 8765
#: navigator specs that need no file or network access
SAFE_NAVIGATORS = ("oracle", "forward", "random", "reference")


class InsecureBindError(InputError):
    """Binding beyond loopback without a token would expose the service to anyone on the network."""


@dataclass(frozen=True)
class ServiceConfig:
    runs_dir: Path
    host: str = "127.0.0.1"
    port: int = DEFAULT_PORT
    token: str | None = None
    max_body_bytes: int = 64 * 1024
    #: connections open at once; requests on further ones are answered 503
    max_connections: int = 64
    max_running_jobs: int = 1  # 0: accept and queue runs but start none (draining, maintenance)
    max_workers_per_job: int = 2
    navigators: tuple[str, ...] = SAFE_NAVIGATORS
    #: `hf:PATH` navigators may name only checkpoints inside these folders
    model_roots: tuple[Path, ...] = ()
    #: VLN-CE episode files and scene folders may be named only inside these folders
    dataset_roots: tuple[Path, ...] = ()
    #: remote navigators (http://..., navila-tcp://...) a run may use, exactly as written
    remote_navigators: tuple[str, ...] = ()
    #: plugin navigators (py:MODULE:FACTORY..., plugin:NAME...) a run may use, exactly as written
    plugin_navigators: tuple[str, ...] = ()
    poll_interval_s: float = 0.5
    extra: dict = field(default_factory=dict, compare=False)

    def __post_init__(self):
        object.__setattr__(self, "runs_dir", Path(self.runs_dir).resolve())
        object.__setattr__(self, "model_roots", tuple(Path(p).resolve() for p in self.model_roots))
        object.__setattr__(self, "dataset_roots", tuple(Path(p).resolve() for p in self.dataset_roots))
        if self.token is None:
            object.__setattr__(self, "token", os.environ.get("NAVSIM_SERVICE_TOKEN") or None)
        from vla_bridge.remote.http_server import is_loopback  # imported here: it loads FastAPI

        if not is_loopback(self.host) and not self.token:
            raise InsecureBindError(
                f"binding to {self.host} (beyond loopback) needs a token: pass --token or set "
                "NAVSIM_SERVICE_TOKEN"
            )
        if self.max_running_jobs < 0 or self.max_workers_per_job < 1 or self.max_connections < 1:
            raise ValueError(
                "max_running_jobs must be >= 0 (0 queues without starting), workers and connections >= 1"
            )


def inside(path: str, roots: tuple[Path, ...]) -> Path | None:
    """The resolved path if it lies inside one of `roots` (symlinks followed), else None (also for a
    symlink loop)."""
    try:
        resolved = Path(path).resolve()
    except (OSError, RuntimeError):
        return None
    for root in roots:
        if resolved == root or root in resolved.parents:
            return resolved
    return None
