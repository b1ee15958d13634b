"""`navsim serve`: evaluation jobs over HTTP, persisted in SQLite, each run by the same `run_eval` the
command line uses."""

from navsim.service.app import create_app
from navsim.service.config import ServiceConfig

__all__ = ["ServiceConfig", "create_app"]
