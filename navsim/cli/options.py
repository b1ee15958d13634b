"""The options several commands share, each declared once: how a VLN-CE file is read, where recordings go,
how a run is executed (backend, navigator servers, retries, fidelity, latency, embodiment), the web
viewer's address, and the check that turns a command's options into an EvalSpec."""

from __future__ import annotations

import argparse

from navsim.engine import embodiment, latency
from navsim.engine.rerun_mode import MODES, RerunMode
from navsim.run.backends import start_workers_early
from navsim.run.spec import BACKENDS, EvalSpec, eval_spec, variant_list
from navsim.run.variants import DENSE
from navsim.support.argtypes import port
from navsim.view import viewer
from scenes.errors import InputError
from scenes.frames import UP_AXES
from scenes.rxr import LANGUAGES
from scenes.vlnce import CONVENTIONS

SPLIT_HELP = "split of the built-in dataset (a VLN-CE file is its own split)"
WORKERS_HELP = "episodes run at once, one process each"
LANGUAGES_HELP = f"comma-separated RxR languages to run ({', '.join(LANGUAGES)}; default: every episode)"
RERUN_HELP = f"where recordings go: {'|'.join(MODES)} (connect takes a viewer's URL)"


#: the options that decide a run's worker processes and what their fork server imports
WORKER_OPTIONS = ("navigator", "variants", "workers", "backend", "navigator_server")


def checked_spec(**options) -> EvalSpec:
    """`eval_spec` for a command that runs it: the options' own checks (workers, variants, ...) are the
    user's to fix. The run's fork server is started first, from the options alone: its imports (about a
    second, several with a model) then overlap the dataset read that checks the spec and the command's own
    imports, instead of following them."""
    _start_workers(options)
    try:
        return eval_spec(**options)
    except ValueError as exc:
        raise InputError(str(exc)) from exc


def _start_workers(options: dict) -> None:
    """`start_workers_early` for the run `options` describe; options that make no spec start nothing
    (eval_spec says what is wrong with them)."""
    plan = {key: options[key] for key in WORKER_OPTIONS if options.get(key) is not None}
    plan["variants"] = variant_list(plan.get("variants", DENSE))
    try:
        spec = EvalSpec(**{**plan, "navigator": plan["navigator"].strip()})
    except (ValueError, InputError):
        return
    start_workers_early(spec)


def add_rerun_option(parser: argparse.ArgumentParser) -> None:
    """`--rerun MODE [URL]`, its words turned into the mode's text by rerun_mode after parsing."""
    parser.add_argument("--rerun", nargs="+", default=["save"], metavar="MODE", help=RERUN_HELP)


def rerun_mode(values: list[str]) -> str:
    """`--rerun`'s words (add_rerun_option) as the mode's text; a bad mode is the user's InputError."""
    text = " ".join(values)
    try:
        mode = RerunMode.parse(text)  # validated here so a typo fails before any episode runs
    except ValueError as exc:
        raise InputError(str(exc)) from exc
    if mode.kind == "spawn" and not viewer.has_display():
        raise viewer.no_display_error(
            "--rerun spawn opens rerun's native viewer; keep --rerun save and look at the run with "
            "`navsim view RUN --web`"
        )
    return text


def add_data_options(p: argparse.ArgumentParser) -> None:
    """How a VLN-CE file and its scene folder are read (docs/user_data.md)."""
    p.add_argument("--scenes-dir", default=None, help="scene folder the file's scene ids resolve in")
    p.add_argument(
        "--convention", choices=CONVENTIONS, default=None, help="coordinate convention of the file"
    )
    p.add_argument(
        "--up-axis", choices=UP_AXES, default=None, help="up axis of the scene meshes (default: glTF's y)"
    )


def add_navigator_server(parser: argparse.ArgumentParser) -> None:
    from navsim.run.navigator_server import OFF, SERVER_MODES

    parser.add_argument(
        "--navigator-server",
        choices=SERVER_MODES,
        default=OFF,
        help="one navigator process per variant, batching all workers' queries (auto: on the GPU if any)",
    )
    parser.add_argument(
        "--gpus",
        default="",
        metavar="0,1,...",
        help="the GPUs (PyTorch's numbers) the navigator servers are placed on (default: every GPU)",
    )


def add_web_options(parser: argparse.ArgumentParser) -> None:
    from navsim.support.rerun_process import LOOPBACK_HOST
    from navsim.view.webview import DEFAULT_PORT

    parser.add_argument(
        "--web",
        action="store_true",
        help="serve rerun's web viewer and the recordings over HTTP (no display)",
    )
    parser.add_argument("--port", type=port, default=DEFAULT_PORT, help="with --web: the one port to open")
    parser.add_argument(
        "--host", default=LOOPBACK_HOST, help="address to bind (on loopback, reach it through an SSH tunnel)"
    )


def add_backend(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--backend", choices=BACKENDS, default="local", help="processes on this machine, or a Ray cluster"
    )
    parser.add_argument("--address", default=None, help="Ray cluster address (with --backend ray)")


def add_retry_errors(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--retry-errors",
        action="store_true",
        help="resuming, run the episodes recorded as errors again (their new records replace them)",
    )


def add_fidelity(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--fidelity",
        choices=("on", "off"),
        default="on",
        help="with dense and other variants: after the episodes, replay dense's queries to the other "
        "variants and run dense again with another seed (the report's fidelity columns)",
    )


def add_latency(parser: argparse.ArgumentParser) -> None:
    """--latency and --while-thinking, in the words navsim.engine.latency.parse_latency reads."""
    parser.add_argument(
        "--latency",
        default=latency.OFF,
        help=f"simulated thinking time per query: {latency.FORMS}; off: the world waits for the navigator",
    )
    parser.add_argument(
        "--while-thinking",
        choices=latency.WHILE_THINKING,
        default=latency.CONTINUE,
        help="with a latency, the robot goes on with its last command or stands until the answer arrives",
    )


def add_embodiment(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--embodiment",
        default=embodiment.WALKING,
        help=f"{' or '.join(embodiment.EMBODIMENTS)}: the robot with its learned controller, or each action "
        "executed exactly, as the reference VLA's training world does (its footprint test, no falls)",
    )


def run_options(args) -> dict:
    """checked_spec's fields that eval and study take from the same options."""
    return dict(
        languages=args.languages,
        workers=args.workers,
        backend=args.backend,
        ray_address=args.address,
        rerun=args.rerun,
        out=args.out,
        navigator_server=args.navigator_server,
        gpus=args.gpus,
        retry_errors=args.retry_errors,
        fidelity=args.fidelity == "on",
        latency=args.latency,
        while_thinking=args.while_thinking,
        embodiment=args.embodiment,
    )
