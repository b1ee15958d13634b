"""The `navsim` command: eval, report, view, video, scenes, navigator serve, and main (the README's main
job)."""

from __future__ import annotations

import argparse
import json
import logging
import math
import os
import sys
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path

from navsim.engine import embodiment, latency
from navsim.engine.episode import LoopConfig, rxr_max_steps
from navsim.engine.rerun_mode import MODES, RerunMode
from navsim.engine.video_compose import DEFAULT_LAYOUT
from navsim.run.navigator_server import NavigatorServerError
from navsim.run.runner import RunFailedError
from navsim.run.sources import BUILTIN, DatasetSpec
from navsim.run.spec import AUTO_FRAME_SIZE, BACKENDS, EvalSpec, eval_spec
from navsim.support import third_party
from navsim.support.argtypes import check_port_free, port
from navsim.view import viewer
from scenes.errors import InputError
from scenes.frames import UP_AXES
from scenes.rxr import LANGUAGES, RXR_SUCCESS_DISTANCE_M
from scenes.vlnce import CONVENTIONS
from vla_bridge.errors import NavigatorError

#: the README's main job: the short study (the reference VLA dense, pruned and glued) with the oracle
#: (upper bound) and forward-only (what a collapsed model does) on the same episodes, in one report
MAIN_EPISODES = 20
MAIN_OUT = "runs/main"
#: set to 1 for a traceback with every error (as --debug)
DEBUG_ENV = "NAVSIM_DEBUG"
#: `navsim scenes info FILE` when no record of the file loads (the report still prints)
NO_USABLE_EPISODE_STATUS = 1
SPLIT_HELP = "split of the built-in dataset (a VLN-CE file is its own split)"
WORKERS_HELP = "episodes run at once, one process each"
VERBOSE_HELP = f"third-party progress bars and every repeat of a warning (or {third_party.VERBOSE_ENV}=1)"
LANGUAGES_HELP = f"comma-separated RxR languages to run ({', '.join(LANGUAGES)}; default: every episode)"
RERUN_HELP = f"where recordings go: {'|'.join(MODES)} (connect takes a viewer's URL)"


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


@contextmanager
def _progress_bar() -> Iterator[Callable]:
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


def _frame_size_arg(text: str) -> int | str:
    """`--frame-size-px`: a number of pixels, or auto (the navigator's stated size, resolved by EvalSpec)."""
    if text == AUTO_FRAME_SIZE:
        return text
    if not text.isdigit():
        raise argparse.ArgumentTypeError(f"expected a number of pixels or {AUTO_FRAME_SIZE!r}, got {text!r}")
    return int(text)


def _eval(args) -> int:
    from navsim.report.tables import write_report
    from navsim.run.runner import run_eval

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
        languages=args.languages,
        workers=args.workers,
        backend=args.backend,
        ray_address=args.address,
        rerun=args.rerun,
        seed=args.seed,
        out=args.out,
        max_steps=args.max_steps,
        success_distance_m=args.success_distance,
        latency=args.latency,
        while_thinking=args.while_thinking,
        embodiment=args.embodiment,
        frame_size_px=args.frame_size_px,
        hfov_deg=args.hfov_deg,
        navigator_server=args.navigator_server,
        gpus=args.gpus,
        retry_errors=args.retry_errors,
        video=args.video,
        fidelity=args.fidelity == "on",
    )
    with _progress_bar() as progress:
        try:
            summary = run_eval(spec, progress=progress)
        except RunFailedError as exc:  # reported below, as a run with some errors is
            summary = exc.summary
    files = write_report([args.out])
    for variant, m in summary.variants.items():
        print(
            f"{variant}: {m['episodes']} finished, {m['errors']} errors, SR {_pct(m['success'])}, "
            f"unsafe {_pct(m['unsafe'])}, SPL {_pct(m['spl'])}"
        )
    print(f"ran {summary.ran}, skipped {summary.skipped} finished; report {files.markdown}")
    if summary.skipped_errors:
        print(f"{summary.skipped_errors} of the skipped episodes had failed: --retry-errors runs them again")
    if summary.errors:
        print(f"first error: {_first_error(args.out)}", file=sys.stderr)
    if summary.episodes and summary.errors == summary.episodes:
        print(f"navsim: error: every episode failed ({summary.errors}); see {args.out}", file=sys.stderr)
        return 1
    return 0


def checked_spec(**options) -> EvalSpec:
    """`eval_spec` for a command: the options' own checks (workers, variants, ...) are the user's to fix."""
    try:
        return eval_spec(**options)
    except ValueError as exc:
        raise InputError(str(exc)) from exc


def _split(args) -> str:
    """`eval --split`: a split of the built-in dataset; a VLN-CE file is one split, so it takes none."""
    if args.split is None:
        return DatasetSpec.split
    if args.dataset != BUILTIN:
        raise InputError(f"--split {args.split}: {args.dataset} is one split already (--split: builtin's)")
    return args.split


def _dataset_spec(args) -> DatasetSpec:
    return DatasetSpec(args.dataset, args.split, args.scenes_dir, args.convention, args.up_axis)


def _first_error(out: str) -> str:
    from navsim.run.results import load_run
    from navsim.run.runner import first_error

    return first_error(load_run(out)[1])


def _pct(estimate: dict) -> str:
    v = estimate["value"]
    return "–" if v is None or math.isnan(v) else f"{100 * v:.1f}%"


def _report(args) -> int:
    from navsim.report.tables import write_report

    files = write_report(args.runs, args.out)
    print(files.markdown.read_text())
    print(f"wrote {files.markdown}, {files.csv}, " + ", ".join(str(p) for p in files.plots))
    return 0


def _view(args) -> int:
    """Open a run's recordings in the rerun viewer, or with --web serve them to a browser (a box without
    a display); with --compare, one episode across variants."""
    from navsim.run.results import RECORDINGS_DIR, load_run
    from navsim.view import webview

    run = load_run(args.run)  # a missing or damaged run folder is the first thing said
    if not args.web:
        viewer.require_display("navsim view RUN")  # before the recordings are looked for
        files = _view_files(args, run)
        print("opening " + " ".join(str(f) for f in files))
        return viewer.open_files(files, args.host)
    with webview.bind(args.host, args.port) as server:  # before any slow work: a taken port fails first
        files = _view_files(args, run)
        webview.serve(webview.Recordings.of(files, Path(args.run) / RECORDINGS_DIR), server)
    return 0


def _view_files(args, loaded: tuple[dict, list[dict]]) -> list[Path]:
    """The recordings `navsim view` opens: the run's, one episode's, or that episode's comparison."""
    from navsim.run.results import RECORDINGS_DIR, recording_path

    run = Path(args.run)
    body, records = loaded
    variants = body["config"]["variants"]
    recordings = run / RECORDINGS_DIR
    if args.compare:
        files = [_comparison(args, loaded)]
    elif args.episode:
        files = [f for v in variants if (f := recording_path(recordings, v, args.episode)).exists()]
        if not files:
            raise InputError(
                f"{run}: episode {args.episode} has no recordings{_recorded(records, recordings)}"
            )
    else:
        files = _episode_recordings(recordings, variants)
    files = [f for f in files if f.exists()]
    if not files:
        raise InputError(f"{run}: no recordings found (was the run made with --rerun off?)")
    return files


def _episode_recordings(recordings: Path, variants: list[str]) -> list[Path]:
    """The run's episode recordings (`VARIANT__EPISODE.rrd`), not other files kept beside them."""
    from navsim.run.results import file_stem

    prefixes = tuple(file_stem(f"{v}__") for v in variants)
    return sorted(f for f in recordings.glob("*.rrd") if f.name.startswith(prefixes))


def _comparison(args, loaded: tuple[dict, list[dict]]) -> Path:
    """One episode's finished variants overlaid in one recording, written to the run's comparisons folder
    (where `navsim view` does not take it for an episode's recording, and it can be opened again)."""
    from navsim.engine.recorder import record_comparison
    from navsim.run.results import COMPARISONS_DIR, results_of
    from navsim.run.sources import load_episodes, load_scene

    run = Path(args.run)
    body, records = loaded
    if not args.episode:
        raise InputError("navsim view --compare needs --episode ID")
    results = results_of(records)
    by_variant = {v: r[args.episode] for v, r in results.items() if args.episode in r}
    if not by_variant:  # checked before the dataset loads: an episode the run never ran is not compared
        raise InputError(f"{run}: episode {args.episode} has no finished results{_finished(results)}")
    dataset = DatasetSpec(**body["config"]["dataset"])
    episode = next((e for e in load_episodes(dataset) if e.episode_id == args.episode), None)
    if episode is None:
        raise InputError(f"{run}: no episode {args.episode} in {dataset}")
    return record_comparison(
        run / COMPARISONS_DIR / f"compare__{args.episode}.rrd",
        f"{run.name}:compare:{args.episode}",
        episode,
        by_variant,
        load_scene(dataset, episode.scene_id).glb_path,
    )


def _recorded(records: list[dict], recordings: Path) -> str:
    """The episode ids that have a recording, for the error about one that has none."""
    from navsim.run.results import recording_path

    ids = {
        str(r["episode_id"])
        for r in records
        if recording_path(recordings, r["variant"], r["episode_id"]).exists()
    }
    if not ids:
        return " (none of its episodes has: was the run made with --rerun off?)"
    return f"; episodes that have: {_first_ids(ids)}"


def _finished(results: dict[str, dict]) -> str:
    """The episode ids that have a finished result, for the error about one that has none."""
    ids = {e for by_episode in results.values() for e in by_episode}
    return f"; episodes that have: {_first_ids(ids)}" if ids else " (none of its episodes has)"


def _first_ids(ids: set[str], shown: int = 5) -> str:
    ordered = sorted(ids, key=lambda e: (len(e), e))
    more = f", ... ({len(ordered)} in all)" if len(ordered) > shown else ""
    return ", ".join(ordered[:shown]) + more


def _video(args) -> int:
    """MP4s of a run's finished episodes (or of those named), one per variant or, with --compare, one per
    episode with its variants side by side."""
    from navsim.engine.video_compose import Layout
    from navsim.report.video import write_run_videos

    try:
        layout = Layout(camera_px=args.camera_px)
    except ValueError as exc:
        raise InputError(f"--camera-px: {exc}") from exc
    for w in write_run_videos(args.run, args.episode or (), compare=args.compare, layout=layout):
        how = "re-rendered from the trajectory" if w.rerendered else "recorded frames"
        print(
            f"{w.encoded.path}: {', '.join(w.variants)} episode {w.episode_id}, {w.encoded.frames} frames, "
            f"{w.encoded.size_bytes / 1e6:.2f} MB, {how}, {w.write_s:.1f} s"
        )
    return 0


def _scenes(args) -> int:
    from scenes import commands

    source = getattr(args, "source", None)
    if source is not None and args.dataset != BUILTIN and source != args.dataset:
        raise InputError(f"two datasets named: {source} and --dataset {args.dataset}; give one")
    dataset = source or args.dataset
    load_kw = (
        {"scene_root": args.scenes_dir, "convention": args.convention, "up_axis": args.up_axis}
        if dataset != BUILTIN
        else {}
    )
    if args.scenes_command == "build":
        print(commands.build(dataset, tuple(args.splits.split(",")), **load_kw))
    elif args.scenes_command == "info":
        report = commands.info(dataset, verbose=args.verbose, **load_kw)
        print(report.text)
        return 0 if report.usable else NO_USABLE_EPISODE_STATUS
    else:
        return _scene_view(args)
    return 0


def _scene_view(args) -> int:
    """A scene's mesh and its navigation grid's free cells in the rerun viewer, a file (--save), or a
    browser (--web, for a box without a display)."""
    import tempfile

    from navsim.view import webview

    if args.save and not args.web:
        print(f"{args.scene_id}: {_record_scene(args, args.save)} free grid cells, saved {args.save}")
        return 0
    if not args.web:
        viewer.require_display(f"navsim scenes view {args.scene_id}")  # before the scene is built
    with tempfile.TemporaryDirectory(prefix="navsim-scene-") as tmp:
        path = Path(args.save or Path(tmp) / "scene.rrd")
        if not args.web:
            print(f"{args.scene_id}: {_record_scene(args, path)} free grid cells")
            return viewer.open_files([path], args.host)
        with webview.bind(args.host, args.port) as server:  # before any slow work: a taken port fails first
            print(f"{args.scene_id}: {_record_scene(args, path)} free grid cells")
            webview.serve(webview.Recordings.of([path], path.parent), server)
    return 0


def _record_scene(args, save: str | Path) -> int:
    """Log the scene to a file; the free cells' count."""
    import numpy as np
    import rerun as rr

    from navsim.engine.recorder import APPLICATION_ID, log_static_scene
    from navsim.run.sources import load_scene
    from scenes.commands import is_scene_file
    from scenes.dataset import SCENE_SUFFIXES, cache_root, load_scene_file

    in_scene_root = args.dataset != BUILTIN and args.scenes_dir is not None
    named_file = Path(args.scene_id).suffix.lower() in SCENE_SUFFIXES and not in_scene_root
    if is_scene_file(args.scene_id) or named_file:  # a mesh or USD file named directly
        scene = load_scene_file(Path(args.scene_id), cache_dir=cache_root(), up_axis=args.up_axis)
    else:
        scene = load_scene(_dataset_spec(args), args.scene_id)
    rec = rr.RecordingStream(APPLICATION_ID, recording_id=f"scene:{args.scene_id}")
    rec.save(save)
    log_static_scene(rec, scene.glb_path)
    ys, xs = np.nonzero(scene.grid.free)
    centres = np.stack([scene.grid.cell_centre(y, x) for y, x in zip(ys, xs, strict=True)])
    floor = np.full((len(centres), 1), scene.floor_height_m + 0.01)
    rec.log(
        "world/navgrid_free",
        rr.Points3D(np.hstack([centres, floor]), radii=0.01, colors=[(0, 160, 255)]),
        static=True,
    )
    rec.flush()
    rec.disconnect()
    return len(centres)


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


def _main_job(args) -> int:
    """The short study and its two bounds on the first MAIN_EPISODES of built-in val_unseen, one report."""
    from navsim.report.tables import write_report
    from navsim.run import study
    from navsim.run.runner import run_eval

    out = Path(args.out)
    specs = [  # all three checked before the first runs
        checked_spec(
            navigator=navigator,
            variants=variants,
            split="val_unseen",
            episodes=args.episodes,
            workers=args.workers,
            rerun=args.rerun,
            out=str(out / navigator),
            max_steps=args.max_steps,
        )
        for navigator, variants in (
            (study.NAVIGATOR, study.SHORT_VARIANTS),
            ("oracle", ("dense",)),
            ("forward", ("dense",)),
        )
    ]
    for spec in specs:
        print(
            f"== {spec.navigator} {', '.join(spec.variants)}: {args.episodes} episodes of val_unseen"
            f" -> {spec.out}"
        )
        with _progress_bar() as progress:
            run_eval(spec, progress=progress)
    files = write_report([spec.out for spec in specs], out)
    print(files.markdown.read_text())
    print(
        json.dumps(
            {"report": str(files.markdown), "csv": str(files.csv), "plots": [str(p) for p in files.plots]}
        )
    )
    return 0


def _study(args) -> int:
    """The reference VLA, dense and compressed, on the same episodes: the full study or its short version."""
    from navsim.run import study

    variants = study.SHORT_VARIANTS if args.short else study.STUDY_VARIANTS
    episodes = args.episodes if args.episodes is not None else (study.SHORT_EPISODES if args.short else None)
    argv = [
        "eval",
        "--navigator",
        study.NAVIGATOR,
        "--variants",
        ",".join(variants),
        "--split",
        args.split,
        "--workers",
        str(args.workers),
        "--out",
        args.out,
        "--navigator-server",
        args.navigator_server,
        "--gpus",
        args.gpus,
        "--backend",
        args.backend,
        "--rerun",
        *args.rerun.split(),
    ]
    if args.address is not None:
        argv += ["--address", args.address]
    if episodes is not None:
        argv += ["--episodes", str(episodes)]
    if args.languages:
        argv += ["--languages", args.languages]
    if args.retry_errors:
        argv.append("--retry-errors")
    argv += ["--fidelity", args.fidelity, "--latency", args.latency, "--while-thinking", args.while_thinking]
    argv += ["--embodiment", args.embodiment]
    return main(argv)


def add_rerun_option(parser: argparse.ArgumentParser) -> None:
    """`--rerun MODE [URL]`, its words turned into the mode's text by rerun_mode after parsing."""
    parser.add_argument("--rerun", nargs="+", default=["save"], metavar="MODE", help=RERUN_HELP)


def _add_data_options(p: argparse.ArgumentParser) -> None:
    """How a VLN-CE file and its scene folder are read (docs/user_data.md)."""
    p.add_argument("--scenes-dir", default=None, help="scene folder the file's scene ids resolve in")
    p.add_argument(
        "--convention", choices=CONVENTIONS, default=None, help="coordinate convention of the file"
    )
    p.add_argument(
        "--up-axis", choices=UP_AXES, default=None, help="up axis of the scene meshes (default: glTF's y)"
    )


def _add_navigator_server(parser: argparse.ArgumentParser) -> None:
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


def _add_web_options(parser: argparse.ArgumentParser) -> None:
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


def _add_backend(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--backend", choices=BACKENDS, default="local", help="processes on this machine, or a Ray cluster"
    )
    parser.add_argument("--address", default=None, help="Ray cluster address (with --backend ray)")


def _add_retry_errors(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--retry-errors",
        action="store_true",
        help="resuming, run the episodes recorded as errors again (their new records replace them)",
    )


def _add_fidelity(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--fidelity",
        choices=("on", "off"),
        default="on",
        help="with dense and other variants: after the episodes, replay dense's queries to the other "
        "variants and run dense again with another seed (the report's fidelity columns)",
    )


def _add_latency(parser: argparse.ArgumentParser) -> None:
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


def _add_embodiment(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--embodiment",
        default=embodiment.WALKING,
        help=f"{' or '.join(embodiment.EMBODIMENTS)}: the robot with its learned controller, or each action "
        "executed exactly, as the reference VLA's training world does (its footprint test, no falls)",
    )


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="navsim", description=__doc__)
    parser.add_argument(
        "--debug",
        action="store_true",
        help=f"show tracebacks of user errors and every usd-core warning too (or {DEBUG_ENV}=1)",
    )
    parser.add_argument("--verbose", action="store_true", help=VERBOSE_HELP)
    sub = parser.add_subparsers(dest="command", required=True)

    ev = sub.add_parser("eval", help="run a navigator (and its compressed variants) on a split")
    ev.add_argument(
        "--navigator",
        required=True,
        help="oracle, teacher, forward, reference, hf:PATH, http://HOST:PORT, py:MODULE:FACTORY, plugin:NAME",
    )
    ev.add_argument("--variants", default="dense", help="comma-separated compression variants")
    ev.add_argument("--dataset", default=BUILTIN, help="builtin or a VLN-CE json[.gz] file")
    _add_data_options(ev)
    ev.add_argument("--split", default=None, help=f"{SPLIT_HELP} (default: {DatasetSpec.split})")
    ev.add_argument("--episodes", type=int, default=None, help="the first N episodes of the split")
    ev.add_argument("--episode-ids", default=None, help="comma-separated episode ids instead")
    ev.add_argument("--languages", default=None, help=LANGUAGES_HELP)
    ev.add_argument("--workers", type=int, default=1, help=WORKERS_HELP)
    _add_backend(ev)
    add_rerun_option(ev)
    ev.add_argument(
        "--seed", type=int, default=0, help="base of every episode's seed (with its variant and id)"
    )
    _add_retry_errors(ev)
    _add_fidelity(ev)
    ev.add_argument(
        "--max-steps",
        type=int,
        default=None,
        help=f"control steps per episode (default: {LoopConfig().max_steps:,}; an RxR dataset: RxR-Habitat's "
        f"500 actions, {rxr_max_steps():,})",
    )
    ev.add_argument(
        "--success-distance",
        type=float,
        default=None,
        help="metres from the goal within which a stop succeeds (default: each goal's radius; an RxR "
        f"dataset: RxR-Habitat's {RXR_SUCCESS_DISTANCE_M:g})",
    )
    ev.add_argument(
        "--frame-size-px",
        type=_frame_size_arg,
        default=EvalSpec.frame_size_px,
        help="square head-camera frames (px); auto: the navigator's stated size (an hf: "
        "checkpoint's processor image size), else 128",
    )
    ev.add_argument(
        "--hfov-deg", type=float, default=EvalSpec.hfov_deg, help="head camera's horizontal field of view"
    )
    ev.add_argument("--out", required=True, help="run folder: created, or resumed if it holds the same run")
    ev.add_argument("--video", action="store_true", help="write an MP4 of each episode as it finishes")
    _add_latency(ev)
    _add_embodiment(ev)
    _add_navigator_server(ev)
    ev.set_defaults(func=_eval)

    rp = sub.add_parser("report", help="tables and plots of one or more run folders")
    rp.add_argument("runs", nargs="+")
    rp.add_argument("--out", default=None, help="folder for the report (default: the first run)")
    rp.set_defaults(func=_report)

    vw = sub.add_parser("view", help="open a run's rerun recordings")
    vw.add_argument("run")
    vw.add_argument("--episode", default=None)
    vw.add_argument("--compare", action="store_true", help="overlay the episode across variants")
    _add_web_options(vw)
    vw.set_defaults(func=_view)

    vd = sub.add_parser("video", help="write MP4s of a run's episodes (RUN/videos)")
    vd.add_argument("run")
    vd.add_argument("--episode", nargs="+", default=None, metavar="ID", help="these episodes (default: all)")
    vd.add_argument("--compare", action="store_true", help="one video per episode, the variants side by side")
    vd.add_argument(
        "--camera-px", type=int, default=DEFAULT_LAYOUT.camera_px, help="the camera panel's size (px)"
    )
    vd.set_defaults(func=_video)

    sc = sub.add_parser("scenes", help="build, inspect or view scenes")
    sc_sub = sc.add_subparsers(dest="scenes_command", required=True)
    for name, text in (("build", "build and cache a dataset's scenes"), ("info", "describe a dataset"),
                       ("view", "show one scene and its navigation grid in rerun")):  # fmt: skip
        p = sc_sub.add_parser(name, help=text)
        if name == "view":
            p.add_argument("scene_id", help="a scene id of the dataset, or a mesh or USD file")
            p.add_argument("--save", default=None, help="write an .rrd file instead of spawning a viewer")
            _add_web_options(p)
            p.add_argument("--split", default="val_unseen", help=SPLIT_HELP)
        else:
            p.add_argument("source", nargs="?", default=None, help="builtin or a VLN-CE json[.gz] file")
        if name == "build":
            p.add_argument("--splits", default="val_seen,val_unseen", help="of the built-in dataset")
        if name == "info":
            p.add_argument(
                "--verbose", action="store_true", help="list every rejected episode, not one line per reason"
            )
        p.add_argument("--dataset", default=BUILTIN, help="builtin or a VLN-CE json[.gz] file")
        _add_data_options(p)
        p.set_defaults(func=_scenes)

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

    from navsim.service.cli import add_serve_parser

    add_serve_parser(sub)

    st = sub.add_parser("study", help="the reference VLA: dense vs pruned vs glued (navsim.run.study)")
    st.add_argument("--short", action="store_true", help="the main job's subset of variants and episodes")
    st.add_argument("--episodes", type=int, default=None, help="default: all (short: 20)")
    st.add_argument("--split", default="val_unseen", help=SPLIT_HELP)
    st.add_argument("--languages", default=None, help=LANGUAGES_HELP)
    st.add_argument("--workers", type=int, default=2, help=WORKERS_HELP)
    add_rerun_option(st)
    st.add_argument("--out", default="runs/study", help="run folder (resumed if it holds the same run)")
    _add_navigator_server(st)
    _add_backend(st)
    _add_retry_errors(st)
    _add_fidelity(st)
    _add_latency(st)
    _add_embodiment(st)
    st.set_defaults(func=_study)

    mj = sub.add_parser(
        "main", help="the README's main job: the short study with the oracle and forward-only, one report"
    )
    mj.add_argument("--episodes", type=int, default=MAIN_EPISODES, help="the first N episodes of val_unseen")
    mj.add_argument("--workers", type=int, default=2, help=WORKERS_HELP)
    mj.add_argument("--max-steps", type=int, default=LoopConfig().max_steps, help="control steps per episode")
    add_rerun_option(mj)
    mj.add_argument("--out", default=MAIN_OUT, help="folder of the three runs and their report")
    mj.set_defaults(func=_main_job)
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


if __name__ == "__main__":
    sys.exit(main())
