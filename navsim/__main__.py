"""`python -m navsim` and the `navsim` command: choose the OpenGL backend, then run the command line."""

from __future__ import annotations

import signal
import sys

from locomotion.gl import configure_gl


def main(argv: list[str] | None = None) -> int:
    """The process's entry point. Its status survives a Ctrl-C that comes once the command has ended,
    while the interpreter finalises (a run that loaded torch takes a while): its work is done by then."""
    configure_gl()  # before navsim.cli's imports bring in mujoco
    from navsim.cli import main as cli_main

    status = cli_main(argv)
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    return status


if __name__ == "__main__":
    sys.exit(main())
