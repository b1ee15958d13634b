"""`navsim report`, `navsim view` and `navsim video`: what a finished run is looked at with (its tables and
plots, its rerun recordings in a viewer or a browser, its episodes as MP4s)."""

from __future__ import annotations

import argparse
from pathlib import Path

from navsim.cli.options import add_web_options
from navsim.engine.video_compose import DEFAULT_LAYOUT
from navsim.run.sources import DatasetSpec
from navsim.view import viewer
from scenes.errors import InputError


def add_report_parsers(sub: argparse._SubParsersAction) -> None:
    rp = sub.add_parser("report", help="tables and plots of one or more run folders")
    rp.add_argument("runs", nargs="+")
    rp.add_argument("--out", default=None, help="folder for the report (default: the first run)")
    rp.set_defaults(func=_report)

    vw = sub.add_parser("view", help="open a run's rerun recordings")
    vw.add_argument("run")
    vw.add_argument("--episode", default=None)
    vw.add_argument("--compare", action="store_true", help="overlay the episode across variants")
    add_web_options(vw)
    vw.set_defaults(func=_view)

    vd = sub.add_parser("video", help="write MP4s of a run's episodes (RUN/videos)")
    vd.add_argument("run")
    vd.add_argument("--episode", nargs="+", default=None, metavar="ID", help="these episodes (default: all)")
    vd.add_argument("--compare", action="store_true", help="one video per episode, the variants side by side")
    vd.add_argument(
        "--camera-px", type=int, default=DEFAULT_LAYOUT.camera_px, help="the camera panel's size (px)"
    )
    vd.set_defaults(func=_video)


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
