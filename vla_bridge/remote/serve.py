"""``navsim navigator serve SPEC``: put any servable navigator behind one of the two protocols."""

from __future__ import annotations

import sys

from vla_bridge.errors import NavigatorSpecError
from vla_bridge.remote.http_server import LOOPBACK_HOST, run_http_server
from vla_bridge.remote.navila_tcp import NavilaTCPServer
from vla_bridge.specs import make_navigator

PROTOCOLS = ("http", "navila-tcp")
DEFAULT_PORTS = {"http": 8765, "navila-tcp": 54321}  # 54321: NaVILA-Bench's default VLM port


def serve(
    spec: str,
    host: str = LOOPBACK_HOST,
    port: int | None = None,
    protocol: str = "http",
    token: str | None = None,
    **options,
) -> None:
    """Serve until interrupted. ``options`` go to the navigator (``device="cuda"``, ``dtype=...``)."""
    if protocol not in PROTOCOLS:
        raise ValueError(f"protocol {protocol!r} is not one of {PROTOCOLS}")
    if protocol == "navila-tcp" and token:
        raise ValueError("NaVILA-Bench's protocol has no authentication; a token cannot be used with it")
    navigator = make_navigator(spec, **options)
    if navigator.needs_privileged:
        navigator.close()
        raise NavigatorSpecError(f"{spec!r}: needs the simulator's privileged state, so it cannot be served")
    port = DEFAULT_PORTS[protocol] if port is None else port
    print(f"serving {spec} ({protocol}) on {host}:{port}", file=sys.stderr, flush=True)
    try:
        if protocol == "http":
            run_http_server(navigator, host, port, token)
        else:
            server = NavilaTCPServer(navigator, host, port)
            try:
                server.serve_forever()
            finally:
                server.server_close()
    finally:
        navigator.close()
