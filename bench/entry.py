"""What every benchmark's command line shares: a user's mistake (a bad option value, a missing file, no
CUDA) is one `bench.NAME: error: ...` line and exit status 2, a navigator server that failed its log's
tail and exit status 1, as `navsim` prints them, not a traceback."""

from __future__ import annotations

import os
import sys
from collections.abc import Callable

from navsim.run.navigator_server import NavigatorServerError
from scenes.errors import InputError


def description(doc: str) -> str:
    """A module docstring's first paragraph as --help's description (its whole first sentence)."""
    return " ".join(doc.split("\n\n")[0].split())


def run_main(main: Callable[[], object], prog: str) -> None:
    """Run a benchmark's `main` as `python -m`; exits with its status (0 unless it returns an int)."""
    try:
        status = main()
    except (InputError, OSError, NavigatorServerError) as exc:
        from navsim.cli import DEBUG_ENV, error_message, error_status

        if os.environ.get(DEBUG_ENV, "") not in ("", "0"):
            raise
        print(f"{prog}: error: {error_message(exc)}", file=sys.stderr)
        raise SystemExit(error_status(exc)) from None
    raise SystemExit(status if isinstance(status, int) else 0)
