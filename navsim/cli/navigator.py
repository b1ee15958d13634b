"""`navsim navigator serve`: a navigator served over HTTP (navsim's API) or NaVILA-Bench's TCP protocol,
its binding checked before the navigator loads."""

from __future__ import annotations

import argparse

from navsim.support.argtypes import check_port_free, port
from scenes.errors import InputError


def add_navigator_parser(sub: argparse._SubParsersAction) -> None:
    nv = sub.add_parser("navigator", help="navigator tools")
    nv_sub = nv.add_subparsers(dest="navigator_command", required=True)
    serve = nv_sub.add_parser("serve", help="serve a navigator over HTTP (loopback by default)")
    serve.add_argument("spec", help="the navigator, as eval's --navigator names it")
    serve.add_argument(
        "--host", default="127.0.0.1", help="address to bind; beyond loopback needs --token (HTTP only)"
    )
    serve.add_argument("--port", type=port, default=None, help="default: 8765 (http), 54321 (navila-tcp)")
    serve.add_argument(
        "--protocol",
        choices=("http", "navila-tcp"),
        default="http",
        help="navsim's HTTP API or NaVILA-Bench's",
    )
    serve.add_argument(
        "--token", default=None, help="bearer token clients must send (required beyond loopback, HTTP)"
    )
    serve.set_defaults(func=_navigator_serve)


def _navigator_serve(args) -> int:
    from vla_bridge import serve
    from vla_bridge.remote.serve import DEFAULT_PORTS

    _check_navigator_binding(args.host, args.protocol, args.token)
    check_port_free(args.host, DEFAULT_PORTS[args.protocol] if args.port is None else args.port)
    try:
        serve(args.spec, host=args.host, port=args.port, protocol=args.protocol, token=args.token)
    except OSError as exc:  # the address is taken or not ours to bind
        port = args.port if args.port is not None else "its default port"
        raise InputError(f"cannot serve on {args.host}:{port}: {exc.strerror or exc}") from exc
    return 0


def _check_navigator_binding(host: str, protocol: str, token: str | None) -> None:
    """`navigator serve`'s options checked before the navigator loads or anything prints."""
    from vla_bridge.remote.http_server import check_binding, is_loopback

    if protocol == "http":
        try:
            check_binding(host, token)
        except ValueError as exc:
            raise InputError(str(exc)) from exc
    elif token:
        raise InputError("--protocol navila-tcp has no authentication: --token cannot be used with it")
    elif not is_loopback(host):
        raise InputError(
            f"--protocol navila-tcp has no authentication, so this command serves it on loopback only (no "
            f"option binds it to {host}): keep --host 127.0.0.1 and tunnel (ssh -L), or use --protocol http "
            "with --token"
        )
