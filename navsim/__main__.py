"""`python -m navsim` and the `navsim` command: choose the OpenGL backend, then run the command line."""

from __future__ import annotations

import sys

from locomotion.gl import configure_gl


def main(argv: list[str] | None = None) -> int:
    configure_gl()  # before navsim.cli's imports bring in mujoco
    from navsim.cli import main as cli_main

    return cli_main(argv)


if __name__ == "__main__":
    sys.exit(main())
