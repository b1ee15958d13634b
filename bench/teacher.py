"""The reference VLA's teacher against the benchmark's oracle on train-split episodes, executed
kinematically as demonstrations are: success, bumps, queries per episode and how predictable the labels
are (vla_bridge.teacher.label_shares). Prints a row each, then one JSON line.

    python -m bench.teacher [--scenes 20]
"""

from __future__ import annotations

import argparse
import json

import numpy as np

from locomotion.gl import configure_gl

configure_gl()  # an entry point: the OpenGL backend, before mujoco is imported

from bench.entry import description  # noqa: E402
from navsim.support.argtypes import at_least  # noqa: E402
from navsim.train.demos import run_oracle  # noqa: E402
from navsim.train.kinematic import Footprint  # noqa: E402
from navsim.train.training import kinematic_success, train_episodes  # noqa: E402
from scenes.builtin import builtin_scene  # noqa: E402
from vla_bridge.actions import parse_action  # noqa: E402
from vla_bridge.navigator import Navigator  # noqa: E402
from vla_bridge.oracle import OracleNavigator  # noqa: E402
from vla_bridge.teacher import PursuitTeacher, label_shares  # noqa: E402


def _blank(pose) -> np.ndarray:
    return np.zeros((1, 1, 3), np.uint8)  # labels and motion do not depend on the frames


def measure(navigator: Navigator, groups) -> dict:
    records = []
    for episodes in groups:
        scene = builtin_scene(episodes[0].scene_id, None)
        footprint = Footprint(scene.grid)
        for episode in episodes:
            geodesic = scene.grid.geodesic_field(np.asarray(episode.goal.position, dtype=float)[:2])
            records.append(run_oracle(episode, _blank, footprint, geodesic, navigator))
    labels = [[parse_action(text) for text in r.labels] for r in records]
    return kinematic_success(records) | label_shares(labels)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=description(__doc__))
    parser.add_argument(
        "--scenes", type=at_least(1), default=20, help="train-split scenes (10 episodes each)"
    )
    args = parser.parse_args(argv)
    groups = train_episodes(range(args.scenes), seed=0, workers=0)
    result = {}
    for name, navigator in (("oracle", OracleNavigator()), ("teacher", PursuitTeacher())):
        row = measure(navigator, groups)
        result[name] = row
        print(
            f"{name:8s} episodes {row['episodes']}  success {row['success_rate']:.3f}  "
            f"bumped {row['collision_rate']:.3f}  queries {row['mean_queries']:.1f}  "
            f"15-deg turns {row['small_turn_share']:.3f}  zig-zags {row['zigzag_share']:.3f}  "
            f"75-cm steps {row['longest_step_share']:.3f}",
            flush=True,
        )
    print(json.dumps(result))


if __name__ == "__main__":
    from bench.entry import run_main

    run_main(main, "bench.teacher")
