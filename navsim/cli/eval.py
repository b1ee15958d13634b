"""`navsim eval`: a navigator and its compressed variants on a split; and how a run is shown while it runs
(a progress bar) and summed up once it ends (a line per variant, its report), which study and main share."""

from __future__ import annotations

import argparse
import math
import sys
from collections.abc import Callable, Iterator
from contextlib import contextmanager

from navsim.cli.options import (
    LANGUAGES_HELP,
    SPLIT_HELP,
    WORKERS_HELP,
    add_backend,
    add_data_options,
    add_embodiment,
    add_fidelity,
    add_latency,
    add_navigator_server,
    add_rerun_option,
    add_retry_errors,
    checked_spec,
    run_options,
)
from navsim.engine.episode import LoopConfig, rxr_max_steps
from navsim.run.runner import RunFailedError
from navsim.run.sources import BUILTIN, DatasetSpec
from navsim.run.spec import AUTO_FRAME_SIZE, EvalSpec
from scenes.errors import InputError
from scenes.rxr import RXR_SUCCESS_DISTANCE_M


def add_eval_parser(sub: argparse._SubParsersAction) -> None:
    ev = sub.add_parser("eval", help="run a navigator (and its compressed variants) on a split")
    ev.add_argument(
        "--navigator",
        required=True,
        help="oracle, teacher, forward, reference, hf:PATH, http://HOST:PORT, py:MODULE:FACTORY, plugin:NAME",
    )
    ev.add_argument("--variants", default="dense", help="comma-separated compression variants")
    ev.add_argument("--dataset", default=BUILTIN, help="builtin or a VLN-CE json[.gz] file")
    add_data_options(ev)
    ev.add_argument("--split", default=None, help=f"{SPLIT_HELP} (default: {DatasetSpec.split})")
    ev.add_argument("--episodes", type=int, default=None, help="the first N episodes of the split")
    ev.add_argument("--episode-ids", default=None, help="comma-separated episode ids instead")
    ev.add_argument("--languages", default=None, help=LANGUAGES_HELP)
    ev.add_argument("--workers", type=int, default=1, help=WORKERS_HELP)
    add_backend(ev)
    add_rerun_option(ev)
    ev.add_argument(
        "--seed", type=int, default=0, help="base of every episode's seed (with its variant and id)"
    )
    add_retry_errors(ev)
    add_fidelity(ev)
    _add_episode_limits(ev)
    _add_camera(ev)
    ev.add_argument("--out", required=True, help="run folder: created, or resumed if it holds the same run")
    ev.add_argument("--video", action="store_true", help="write an MP4 of each episode as it finishes")
    add_latency(ev)
    add_embodiment(ev)
    add_navigator_server(ev)
    ev.set_defaults(func=_eval)


def _add_episode_limits(parser: argparse.ArgumentParser) -> None:
    """When an episode ends without a stop, and how near the goal a stop succeeds."""
    parser.add_argument(
        "--max-steps",
        type=int,
        default=None,
        help=f"control steps per episode (default: {LoopConfig().max_steps:,}; an RxR dataset: RxR-Habitat's "
        f"500 actions, {rxr_max_steps():,})",
    )
    parser.add_argument(
        "--success-distance",
        type=float,
        default=None,
        help="metres from the goal within which a stop succeeds (default: each goal's radius; an RxR "
        f"dataset: RxR-Habitat's {RXR_SUCCESS_DISTANCE_M:g})",
    )


def _add_camera(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--frame-size-px",
        type=_frame_size_arg,
        default=EvalSpec.frame_size_px,
        help="square head-camera frames (px); auto: the navigator's stated size (an hf: "
        "checkpoint's processor image size), else 128",
    )
    parser.add_argument(
        "--hfov-deg", type=float, default=EvalSpec.hfov_deg, help="head camera's horizontal field of view"
    )


def _frame_size_arg(text: str) -> int | str:
    """`--frame-size-px`: a number of pixels, or auto (the navigator's stated size, resolved by EvalSpec)."""
    if text == AUTO_FRAME_SIZE:
        return text
    if not text.isdigit():
        raise argparse.ArgumentTypeError(f"expected a number of pixels or {AUTO_FRAME_SIZE!r}, got {text!r}")
    return int(text)


def _eval(args) -> int:
    spec = checked_spec(
        navigator=args.navigator,
        variants=args.variants,
        dataset=args.dataset,
        split=_split(args),
        scenes_dir=args.scenes_dir,
        convention=args.convention,
        up_axis=args.up_axis,
        episodes=args.episodes,
        episode_ids=args.episode_ids,
        seed=args.seed,
        max_steps=args.max_steps,
        success_distance_m=args.success_distance,
        frame_size_px=args.frame_size_px,
        hfov_deg=args.hfov_deg,
        video=args.video,
        **run_options(args),
    )
    return run_and_summarise(spec)


def _split(args) -> str:
    """`eval --split`: a split of the built-in dataset; a VLN-CE file is one split, so it takes none."""
    if args.split is None:
        return DatasetSpec.split
    if args.dataset != BUILTIN:
        raise InputError(f"--split {args.split}: {args.dataset} is one split already (--split: builtin's)")
    return args.split


def run_and_summarise(spec: EvalSpec) -> int:
    """Run `spec` under a progress bar, write its report and print a line per variant; status 1 when every
    episode failed (a run with some errors is reported as any other)."""
    from navsim.report.tables import write_report
    from navsim.run.runner import run_eval

    with progress_bar() as progress:
        try:
            summary = run_eval(spec, progress=progress)
        except RunFailedError as exc:  # reported below, as a run with some errors is
            summary = exc.summary
    files = write_report([spec.out])
    for variant, m in summary.variants.items():
        print(
            f"{variant}: {m['episodes']} finished, {m['errors']} errors, SR {_pct(m['success'])}, "
            f"unsafe {_pct(m['unsafe'])}, SPL {_pct(m['spl'])}"
        )
    print(f"ran {summary.ran}, skipped {summary.skipped} finished; report {files.markdown}")
    if summary.skipped_errors:
        print(f"{summary.skipped_errors} of the skipped episodes had failed: --retry-errors runs them again")
    if summary.errors:
        print(f"first error: {_first_error(spec.out)}", file=sys.stderr)
    if summary.episodes and summary.errors == summary.episodes:
        print(f"navsim: error: every episode failed ({summary.errors}); see {spec.out}", file=sys.stderr)
        return 1
    return 0


@contextmanager
def progress_bar() -> Iterator[Callable]:
    """A bar whose clock starts with the run, not at its first episode (else its first rate is absurd);
    it shows itself only once an episode has finished, so a run refused at its start prints none. It is
    closed however the run ends, so what is printed next (a Ctrl-C's line) starts on a line of its own."""
    from tqdm import tqdm

    bar = tqdm(unit="ep", dynamic_ncols=True, delay=1e-3)  # any delay > 0 hides it until its first update

    def update(p) -> None:
        bar.total = p.total
        sr = "–" if math.isnan(p.success_rate) else f"{100 * p.success_rate:.0f}%"
        bar.set_postfix_str(f"SR {sr}, last {p.key} {p.status}", refresh=False)
        bar.update(1)  # draws (at most every 0.1 s), and marks the bar as shown for its closing line

    try:
        yield update
    finally:
        bar.close()


def _first_error(out: str) -> str:
    from navsim.run.results import load_run
    from navsim.run.runner import first_error

    return first_error(load_run(out)[1])


def _pct(estimate: dict) -> str:
    v = estimate["value"]
    return "–" if v is None or math.isnan(v) else f"{100 * v:.1f}%"
