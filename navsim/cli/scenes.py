"""`navsim scenes build|info|view`: a dataset's scenes built and cached, a dataset described, one scene and
its navigation grid shown in rerun."""

from __future__ import annotations

import argparse
from pathlib import Path

from navsim.cli.options import SPLIT_HELP, add_data_options, add_web_options
from navsim.run.sources import BUILTIN, DatasetSpec
from navsim.view import viewer
from scenes.errors import InputError

#: `navsim scenes info FILE` when no record of the file loads (the report still prints)
NO_USABLE_EPISODE_STATUS = 1


def add_scenes_parser(sub: argparse._SubParsersAction) -> None:
    sc = sub.add_parser("scenes", help="build, inspect or view scenes")
    sc_sub = sc.add_subparsers(dest="scenes_command", required=True)
    for name, text in (("build", "build and cache a dataset's scenes"), ("info", "describe a dataset"),
                       ("view", "show one scene and its navigation grid in rerun")):  # fmt: skip
        p = sc_sub.add_parser(name, help=text)
        if name == "view":
            p.add_argument("scene_id", help="a scene id of the dataset, or a mesh or USD file")
            p.add_argument("--save", default=None, help="write an .rrd file instead of spawning a viewer")
            add_web_options(p)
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
        add_data_options(p)
        p.set_defaults(func=_scenes)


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


def _dataset_spec(args) -> DatasetSpec:
    return DatasetSpec(args.dataset, args.split, args.scenes_dir, args.convention, args.up_axis)
