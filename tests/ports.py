"""A free TCP port on loopback, for the tests that start real servers."""

import socket

LOOPBACK_HOST = "127.0.0.1"


def free_port() -> int:
    """A port nothing listens on now (the OS picks it); the caller's server binds it next."""
    with socket.socket() as s:
        s.bind((LOOPBACK_HOST, 0))
        return s.getsockname()[1]
