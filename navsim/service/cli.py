"""`navsim serve`: the options of the evaluation service."""

from __future__ import annotations

import argparse

from navsim.service.config import DEFAULT_PORT, SAFE_NAVIGATORS, ServiceConfig
from navsim.support.argtypes import at_least, check_port_free, navigator_kinds, port, simple_navigator_kinds


def _serve(args) -> int:
    from navsim.service.app import serve

    check_port_free(args.host, args.port)  # a taken port: one line before the service logs anything
    config = ServiceConfig(
        runs_dir=args.runs_dir,
        host=args.host,
        port=args.port,
        token=args.token,
        max_running_jobs=args.max_jobs,
        max_workers_per_job=args.max_workers,
        max_connections=args.max_connections,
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
    sv.add_argument("--port", type=port, default=DEFAULT_PORT)
    sv.add_argument("--runs-dir", default="runs/service")
    sv.add_argument("--token", default=None, help="bearer token (or NAVSIM_SERVICE_TOKEN)")
    sv.add_argument("--max-jobs", type=at_least(0), default=1, help="jobs running at once; the others queue")
    sv.add_argument("--max-workers", type=at_least(1), default=2, help="worker processes a job may ask for")
    sv.add_argument(
        "--max-connections",
        type=at_least(1),
        default=ServiceConfig.max_connections,
        help="connections open at once; further ones get 503",
    )
    sv.add_argument(
        "--navigators",
        type=navigator_kinds,
        default=",".join(SAFE_NAVIGATORS),
        help=f"comma-separated navigator kinds runs may name, of {', '.join(simple_navigator_kinds())} "
        "(hf:, URL and plugin navigators have their own options); an unknown kind is refused",
    )
    sv.add_argument("--model-root", action="append", default=[], help="folder hf:PATH checkpoints may be in")
    sv.add_argument("--dataset-root", action="append", default=[], help="folder VLN-CE files may be in")
    sv.add_argument("--remote-navigator", action="append", default=[], help="an allowed navigator URL")
    sv.add_argument(
        "--plugin", action="append", default=[], help="an allowed plugin navigator (py:... or plugin:NAME)"
    )
    sv.set_defaults(func=_serve)
