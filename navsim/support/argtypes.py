"""What the command line's numeric options accept, and the one check that a server's port is free: each
defined once, so every command refuses the same mistake with the same line."""

from __future__ import annotations

import argparse
import errno
import socket
from collections.abc import Callable

from scenes.errors import InputError

MAX_PORT = 65535


def port(text: str) -> int:
    """`--port`: 0 (any free port) to 65535; argparse turns the refusal into its one-line usage error."""
    value = _integer(text)
    if not 0 <= value <= MAX_PORT:
        raise argparse.ArgumentTypeError(f"expected a port number 0..{MAX_PORT}, got {text}")
    return value


def at_least(minimum: int) -> Callable[[str], int]:
    """An integer option's type that refuses values below `minimum` (`--episodes 0`, `--max-jobs -1`)."""

    def parse(text: str) -> int:
        value = _integer(text)
        if value < minimum:
            raise argparse.ArgumentTypeError(f"expected an integer >= {minimum}, got {text}")
        return value

    return parse


def _integer(text: str) -> int:
    try:
        return int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from None


def bind_error(host: str, port: int, exc: OSError) -> InputError:
    """Why HOST:PORT cannot be listened on, as the line every server command prints."""
    if exc.errno == errno.EADDRINUSE:
        return InputError(f"port {port} on {host} is in use: pick another with --port")
    return InputError(f"cannot listen on {host}:{port}: {exc.strerror or exc}")


def check_port_free(host: str, port: int) -> None:
    """Bind HOST:PORT and let it go, before a server that binds it itself (uvicorn) starts: a taken port is
    then one line before anything prints, not the server's late log and exit status."""
    try:
        infos = socket.getaddrinfo(host, port, type=socket.SOCK_STREAM, flags=socket.AI_PASSIVE)
        family, kind, proto, _, address = infos[0]
        with socket.socket(family, kind, proto) as s:
            s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)  # as uvicorn does: TIME_WAIT is not taken
            s.bind(address)
    except OSError as exc:
        raise bind_error(host, port, exc) from exc


def simple_navigator_kinds() -> tuple[str, ...]:
    """The navigator kinds named by a word alone (oracle, forward[:CM], ...), from the spec grammar."""
    from vla_bridge.specs import SPEC_FORMS

    return tuple(kind for form in SPEC_FORMS if ":" not in (kind := form.split("[")[0]))


def navigator_kinds(text: str) -> str:
    """`navsim serve --navigators`: a comma-separated list of known kinds (a typo would allow nothing)."""
    kinds = [k.strip() for k in text.split(",")]
    unknown = [k for k in kinds if k not in simple_navigator_kinds()]
    if unknown:
        raise argparse.ArgumentTypeError(
            f"unknown navigator kind(s) {', '.join(map(repr, unknown))}; expected a comma-separated list of "
            + ", ".join(simple_navigator_kinds())
        )
    return ",".join(kinds)
