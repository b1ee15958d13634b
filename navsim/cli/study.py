"""`navsim study`, the reference VLA dense, pruned and glued on the same episodes, and `navsim main`, the
README's main job: the short study with the oracle (upper bound) and forward-only (what a collapsed model
does) on the same episodes, in one report."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from navsim.cli.eval import progress_bar, run_and_summarise
from navsim.cli.options import (
    LANGUAGES_HELP,
    SPLIT_HELP,
    WORKERS_HELP,
    add_backend,
    add_embodiment,
    add_fidelity,
    add_latency,
    add_navigator_server,
    add_rerun_option,
    add_retry_errors,
    checked_spec,
    run_options,
)
from navsim.engine.episode import LoopConfig

MAIN_EPISODES = 20
MAIN_OUT = "runs/main"


def add_study_parsers(sub: argparse._SubParsersAction) -> None:
    st = sub.add_parser("study", help="the reference VLA: dense vs pruned vs glued (navsim.run.study)")
    st.add_argument("--short", action="store_true", help="the main job's subset of variants and episodes")
    st.add_argument("--episodes", type=int, default=None, help="default: all (short: 20)")
    st.add_argument("--split", default="val_unseen", help=SPLIT_HELP)
    st.add_argument("--languages", default=None, help=LANGUAGES_HELP)
    st.add_argument("--workers", type=int, default=2, help=WORKERS_HELP)
    add_rerun_option(st)
    st.add_argument("--out", default="runs/study", help="run folder (resumed if it holds the same run)")
    add_navigator_server(st)
    add_backend(st)
    add_retry_errors(st)
    add_fidelity(st)
    add_latency(st)
    add_embodiment(st)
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


def _study(args) -> int:
    """The reference VLA, dense and compressed, on the same episodes: the full study or its short version,
    run and summed up as `navsim eval` does."""
    from navsim.run import study

    episodes = args.episodes if args.episodes is not None else (study.SHORT_EPISODES if args.short else None)
    spec = checked_spec(
        navigator=study.NAVIGATOR,
        variants=study.SHORT_VARIANTS if args.short else study.STUDY_VARIANTS,
        split=args.split,
        episodes=episodes,
        **run_options(args),
    )
    return run_and_summarise(spec)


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
        with progress_bar() as progress:
            run_eval(spec, progress=progress)
    files = write_report([spec.out for spec in specs], out)
    print(files.markdown.read_text())
    print(
        json.dumps(
            {"report": str(files.markdown), "csv": str(files.csv), "plots": [str(p) for p in files.plots]}
        )
    )
    return 0
