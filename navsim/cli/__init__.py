"""The `navsim` command line: the parser, assembled from one module per command group, and `main`, which
runs a command and says a user's error in one line with its exit status.

    options.py    the options several commands share, and the check that makes them an EvalSpec
    eval.py       navsim eval, and the progress bar and summary lines a run is shown with
    study.py      navsim study and navsim main (the README's main job)
    report.py     navsim report, view and video: what a finished run is looked at with
    scenes.py     navsim scenes build, info and view
    navigator.py  navsim navigator serve

`navsim serve` is the service's own (navsim.service.cli). The command modules import options.py (study.py
eval.py too), never this module; only this module imports them all."""

from __future__ import annotations

import argparse
import logging
import os
import sys

from navsim.cli.eval import add_eval_parser
from navsim.cli.navigator import add_navigator_parser
from navsim.cli.options import rerun_mode
from navsim.cli.report import add_report_parsers
from navsim.cli.scenes import add_scenes_parser
from navsim.cli.study import add_study_parsers
from navsim.run.navigator_server import NavigatorServerError
from navsim.run.runner import RunFailedError
from navsim.support import third_party
from navsim.view import viewer
from scenes.errors import InputError
from vla_bridge.errors import NavigatorError

DESCRIPTION = (
    "The `navsim` command: eval, report, view, video, scenes, navigator serve, and main (the README's main "
    "job)."
)
#: set to 1 for a traceback with every error (as --debug)
DEBUG_ENV = "NAVSIM_DEBUG"
VERBOSE_HELP = f"third-party progress bars and every repeat of a warning (or {third_party.VERBOSE_ENV}=1)"


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="navsim", description=DESCRIPTION)
    parser.add_argument(
        "--debug",
        action="store_true",
        help=f"show tracebacks of user errors and every usd-core warning too (or {DEBUG_ENV}=1)",
    )
    parser.add_argument("--verbose", action="store_true", help=VERBOSE_HELP)
    sub = parser.add_subparsers(dest="command", required=True)
    add_eval_parser(sub)
    add_report_parsers(sub)  # report, view, video
    add_scenes_parser(sub)
    add_navigator_parser(sub)
    from navsim.service.cli import add_serve_parser

    add_serve_parser(sub)
    add_study_parsers(sub)  # study, main
    _add_debug(parser)
    _show_defaults(parser)
    return parser


class _DefaultsShown(argparse.ArgumentDefaultsHelpFormatter):
    """Every option's default after its help, where it has one worth saying (not None, False or [])."""

    def _get_help_string(self, action: argparse.Action) -> str | None:
        unsaid = action.default is None or action.default is False or action.default == []
        if unsaid or action.default == argparse.SUPPRESS or action.help is None:
            return action.help
        if isinstance(action.default, list):  # --rerun's words
            return f"{action.help} (default: {' '.join(map(str, action.default))})"
        return super()._get_help_string(action)


def _show_defaults(parser: argparse.ArgumentParser) -> None:
    parser.formatter_class = _DefaultsShown
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for command in action.choices.values():
                _show_defaults(command)


def _add_debug(parser: argparse.ArgumentParser) -> None:
    """--debug and --verbose after any command too (`navsim eval ... --debug`), as well as before it."""
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for command in action.choices.values():
                command.add_argument(
                    "--debug",
                    action="store_true",
                    default=argparse.SUPPRESS,
                    help="tracebacks on errors, every usd-core warning",
                )
                if "--verbose" not in command._option_string_actions:  # scenes info's own: list more
                    command.add_argument(
                        "--verbose", action="store_true", default=argparse.SUPPRESS, help=VERBOSE_HELP
                    )
                _add_debug(command)


class _Formatter(logging.Formatter):
    def format(self, record: logging.LogRecord) -> str:
        return f"navsim: {record.levelname.lower()}: {record.getMessage()}"


def _log_as_navsim(debug: bool) -> None:
    """Warnings (rejected records, a doubtful floor, usd-core's warnings one line per kind) as
    `navsim: warning: ...` lines on stderr; with --debug every one of usd-core's warnings too."""
    root = logging.getLogger()
    if not root.handlers:
        handler = logging.StreamHandler()
        handler.setFormatter(_Formatter())
        root.addHandler(handler)
        root.setLevel(logging.WARNING)
    if debug:
        from scenes import usd_diagnostics

        logging.getLogger(usd_diagnostics.__name__).setLevel(logging.DEBUG)


def main(argv: list[str] | None = None) -> int:
    """Run a command. Input the user can fix (InputError) and the system's refusals (OSError: a missing
    file, a taken port) are one `navsim: error:` line and exit status 2; a navigator server that failed is
    its log's tail and exit status 1, as a navigator that failed while the run prepared it and a run whose
    every episode failed are one line; Ctrl-C is one line and 130; other errors are bugs and keep their
    traceback. --debug (or NAVSIM_DEBUG=1) shows every traceback, and each of usd-core's warnings."""
    args = build_parser().parse_args(argv)
    debug = args.debug or os.environ.get(DEBUG_ENV, "") not in ("", "0")
    third_party.choose_output(args.verbose)
    _log_as_navsim(debug)
    try:
        if hasattr(args, "rerun"):
            args.rerun = rerun_mode(args.rerun)
        return args.func(args)
    except (InputError, OSError, NavigatorServerError, NavigatorError, RunFailedError) as exc:
        if debug:
            raise
        print(f"navsim: error: {error_message(exc)}", file=sys.stderr)
        return error_status(exc)
    except KeyboardInterrupt:  # the run's servers and workers are stopped on the way out
        if debug:
            raise
        runs = hasattr(args, "rerun")  # eval, study, main: the commands that run episodes
        resumes = "; the same command resumes the run from its recorded episodes" if runs else ""
        print(f"navsim: interrupted{resumes}", file=sys.stderr)
        return viewer.INTERRUPTED_STATUS


def error_message(exc: InputError | OSError | NavigatorServerError | NavigatorError | RunFailedError) -> str:
    """A user's error as its one line says it: with the command line's option names."""
    return exc.cli_message() if isinstance(exc, InputError) else str(exc)


def error_status(exc: InputError | OSError | NavigatorServerError | NavigatorError | RunFailedError) -> int:
    """2 for what the user can fix; 1 for a run a navigator server ended (its log's tail says why), a
    navigator that failed while the run prepared it (a model that does not load), or a run whose every
    episode failed."""
    return 1 if isinstance(exc, (NavigatorServerError, NavigatorError, RunFailedError)) else 2
