"""What the fidelity stage adds to a study's time: the episodes with fidelity off, then the same folder
resumed with it on, which runs only the stage (dense's replay to every other variant and its floor run).

    python -m bench.fidelity_cost [--episodes 20] [--workers 2] [--variants all|short|A,B] [--max-steps N]

`ratio` is (episodes + stage) / episodes: the study's time with fidelity over its time without. Both parts
run in one call on the same machine, from a temporary run folder (removed after). The last line is JSON.
"""

from __future__ import annotations

import argparse
import json
import shutil
import tempfile
import time
from pathlib import Path

from locomotion.gl import configure_gl

configure_gl()  # an entry point: the OpenGL backend, before mujoco is imported

from bench.entry import description  # noqa: E402
from navsim.cli.options import checked_spec  # noqa: E402
from navsim.run import study  # noqa: E402
from navsim.run.results import load_fidelity  # noqa: E402
from navsim.run.runner import run_eval  # noqa: E402
from navsim.support.argtypes import at_least  # noqa: E402


def _variants(text: str) -> tuple[str, ...]:
    named = {"all": study.STUDY_VARIANTS, "short": study.SHORT_VARIANTS}
    return named.get(text) or tuple(v.strip() for v in text.split(",") if v.strip())


def _timed_run(out: Path, fidelity: bool, args) -> float:
    spec = checked_spec(
        navigator=study.NAVIGATOR,
        variants=_variants(args.variants),
        split="val_unseen",
        episodes=args.episodes,
        workers=args.workers,
        rerun="off",
        out=str(out),
        max_steps=args.max_steps,
        fidelity=fidelity,
    )
    t0 = time.perf_counter()
    run_eval(spec)
    return time.perf_counter() - t0


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=description(__doc__))
    parser.add_argument("--episodes", type=at_least(1), default=study.SHORT_EPISODES)
    parser.add_argument("--workers", type=at_least(1), default=2)
    parser.add_argument("--variants", default="all", help="all | short | a comma-separated list")
    parser.add_argument("--max-steps", type=at_least(1), default=None, help="the loop's step cap")
    args = parser.parse_args(argv)
    out = Path(tempfile.mkdtemp(prefix="fidelity_cost_"))
    try:
        episodes_s = _timed_run(out, False, args)  # variants are built here, so the stage pays none
        stage_s = _timed_run(out, True, args)
        stage = load_fidelity(out)
    finally:
        shutil.rmtree(out, ignore_errors=True)
    replays = [r for r in stage if "queries" in r]
    queries = sum(len(q) for r in replays for q in r["queries"].values())
    figures = {
        "episodes": args.episodes,
        "variants": len(_variants(args.variants)),
        "workers": args.workers,
        "max_steps": args.max_steps,
        "episodes_s": round(episodes_s, 1),
        "fidelity_stage_s": round(stage_s, 1),
        "ratio": round((episodes_s + stage_s) / episodes_s, 3),
        "replayed_queries": queries,
        "stage_errors": sum(r["status"] != "ok" for r in stage),
    }
    print(f"episodes (fidelity off): {episodes_s:.1f} s; fidelity stage: {stage_s:.1f} s")
    print(f"study with fidelity / without: {figures['ratio']:.3f}x ({queries} replayed queries)")
    print(json.dumps(figures))
    return figures


if __name__ == "__main__":
    from bench.entry import run_main

    run_main(main, "bench.fidelity_cost")
