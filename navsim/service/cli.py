"""`navsim serve`: the options of the evaluation service."""

from __future__ import annotations

import argparse

from navsim.service.config import DEFAULT_PORT, SAFE_NAVIGATORS, ServiceConfig


def _serve(args) -> int:
    from navsim.service.app import serve

    config = ServiceConfig(
        runs_dir=args.runs_dir,
        host=args.host,
        port=args.port,
        token=args.token,
        max_running_jobs=args.max_jobs,
        max_workers_per_job=args.max_workers,
        navigators=tuple(args.navigators.split(",")),
        model_roots=tuple(args.model_root),
        dataset_roots=tuple(args.dataset_root),
        remote_navigators=tuple(args.remote_navigator),
        plugin_navigators=tuple(args.plugin),
    )
    serve(config)
    return 0


def add_serve_parser(sub: argparse._SubParsersAction) -> None:
    sv = sub.add_parser("serve", help="the evaluation service: runs over HTTP, persisted and resumable")
    sv.add_argument("--host", default="127.0.0.1", help="loopback by default; elsewhere needs --token")
    sv.add_argument("--port", type=int, default=DEFAULT_PORT)
    sv.add_argument("--runs-dir", default="runs/service")
    sv.add_argument("--token", default=None, help="bearer token (or NAVSIM_SERVICE_TOKEN)")
    sv.add_argument("--max-jobs", type=int, default=1, help="jobs running at once; the others queue")
    sv.add_argument("--max-workers", type=int, default=2, help="worker processes a job may ask for")
    sv.add_argument("--navigators", default=",".join(SAFE_NAVIGATORS), help="navigator kinds runs may name")
    sv.add_argument("--model-root", action="append", default=[], help="folder hf:PATH checkpoints may be in")
    sv.add_argument("--dataset-root", action="append", default=[], help="folder VLN-CE files may be in")
    sv.add_argument("--remote-navigator", action="append", default=[], help="an allowed navigator URL")
    sv.add_argument(
        "--plugin", action="append", default=[], help="an allowed plugin navigator (py:... or plugin:NAME)"
    )
    sv.set_defaults(func=_serve)
