"""Episode maps: which episodes a report draws, and what a drawn map shows."""

from dataclasses import asdict

import numpy as np
from PIL import Image

from navsim.engine.trace import END_MAX_STEPS, END_STOP, CollisionEvent, EpisodeResult, FallEvent
from navsim.report.tables import write_report
from navsim.report.topdown import (
    CAPTION_FAILURE,
    CAPTION_NOTHING_HELPS,
    CAPTION_PRUNED_FAILS,
    CAPTION_RECOVERED,
    CAPTION_SUCCESS,
    MAPS_DIR,
    RowKinds,
    draw_map,
    select_episodes,
)
from navsim.run.results import STATUS_OK, RunStore, episode_key
from navsim.run.sources import DatasetSpec, load_episodes
from tests.navsim_fixtures import episode, room_scene

KINDS = RowKinds("dense", pruned=("wanda-2:4",), corrected=("wanda-2:4+gluestick-16", "wanda-2:4+eora-48"))


def test_maps_show_a_broken_a_recovered_and_a_hopeless_episode():
    success = {
        "dense": {"a": True, "b": True, "c": True, "d": False},
        "wanda-2:4": {"a": True, "b": False, "c": False, "d": False},
        "wanda-2:4+gluestick-16": {"a": True, "b": False, "c": True, "d": True},
        "wanda-2:4+eora-48": {"a": True, "b": False, "c": False, "d": True},
    }
    chosen = {s.caption: s.episode_id for s in select_episodes(success, KINDS)}
    assert chosen[CAPTION_RECOVERED] == "c" and chosen[CAPTION_NOTHING_HELPS] == "b"
    assert chosen[CAPTION_PRUNED_FAILS] in {"b", "c"}


def test_a_caption_with_no_matching_episode_is_left_out():
    success = {"dense": {"a": True}, "wanda-2:4": {"a": True}, "wanda-2:4+gluestick-16": {"a": True}}
    assert select_episodes(success, KINDS) == []


def test_without_compressed_rows_a_success_and_a_failure_are_shown():
    chosen = select_episodes({"oracle": {"x": False, "y": True, "z": True}}, RowKinds("oracle"))
    assert [(s.caption, s.episode_id) for s in chosen] == [(CAPTION_SUCCESS, "y"), (CAPTION_FAILURE, "x")]


def _metrics(success: bool, unsafe: bool) -> dict:
    return {
        "success": success,
        "oracle_success": success,
        "unsafe": unsafe,
        "collided": unsafe,
        "fell": False,
        "spl": float(success),
        "ndtw": 0.5,
        "path_length_m": 3.0,
        "distance_to_goal_m": 1.0,
        "collisions": int(unsafe),
        "invalid_actions": 0,
        "peak_rss_mb": 900.0,
        "peak_gpu_mb": None,
    }


def _result(ep, xy, *, success, collisions=(), fall_at_s=None):
    trajectory = [(0.2 * i, float(x), float(y), 0.3, 0.0) for i, (x, y) in enumerate(xy)]
    events = [
        CollisionEvent(1.0, 50, "FL_calf", "wall_0", "wall_0", "wall", 20.0, (*c, 0.2)) for c in collisions
    ]
    fall = FallEvent(fall_at_s, 100, "tilt", 0.1, 1.2) if fall_at_s is not None else None
    return EpisodeResult(
        episode_id=ep.episode_id,
        scene_id=ep.scene_id,
        metrics=_metrics(success, bool(collisions)),
        end_reason=END_STOP if success else END_MAX_STEPS,
        trajectory=trajectory,
        actions=[],
        collisions=events,
        fall=fall,
        timings={},
    )


def _pixels_near(image: np.ndarray, rgb: tuple[int, int, int], tolerance: int = 12) -> int:
    return int((np.abs(image[..., :3].astype(int) - rgb).max(axis=-1) <= tolerance).sum())


def test_a_map_draws_the_floor_plan_each_trajectory_and_the_fall(tmp_path):
    scene = room_scene()
    ep = episode((-2.0, 0.0), 0.0, (2.0, 0.0))
    line = np.stack([np.linspace(-2.0, 2.0, 30), np.zeros(30)], axis=1)
    results = {
        "dense": _result(ep, line, success=True),
        "wanda-2:4": _result(
            ep, line[:15] + [0.0, 1.0], success=False, collisions=[(-0.5, 1.0)], fall_at_s=2.8
        ),
    }
    path = draw_map(scene.grid, ep, results, tmp_path / "map.png", "a test episode")
    image = np.asarray(Image.open(path).convert("RGB"))
    assert _pixels_near(image, (31, 119, 180)) > 200  # tab10 blue: the first row's line
    assert _pixels_near(image, (255, 127, 14)) > 100  # tab10 orange: the second row's
    assert _pixels_near(image, (255, 0, 0), tolerance=30) > 20  # the fall's red star
    dark = _pixels_near(image, (89, 89, 89), tolerance=4)  # the walls, grey 0.35
    assert dark > 500


def test_the_report_of_a_run_on_the_builtin_dataset_writes_and_links_its_maps(tmp_path):
    spec = DatasetSpec()
    episodes = load_episodes(spec)[:2]
    store = RunStore(tmp_path / "run")
    store.open({"navigator": "reference", "variants": ["dense", "wanda-2:4"], "dataset": asdict(spec)})
    for variant, outcomes in (("dense", (True, True)), ("wanda-2:4", (False, True))):
        for ep, ok in zip(episodes, outcomes, strict=True):
            path = np.asarray(ep.reference_path)[:, :2]
            result = _result(ep, path if ok else path[:2], success=ok)
            store.append(
                {
                    "key": episode_key(variant, ep.episode_id),
                    "variant": variant,
                    "episode_id": ep.episode_id,
                    "status": STATUS_OK,
                    "result": result.to_json(),
                }
            )
    files = write_report([tmp_path / "run"])
    assert [p.name for p in files.maps] == [f"episode_{episodes[0].episode_id}.png"]
    assert files.maps[0].parent == tmp_path / "run" / MAPS_DIR
    text = files.markdown.read_text()
    assert CAPTION_PRUNED_FAILS in text and f"({MAPS_DIR}/episode_{episodes[0].episode_id}.png)" in text
