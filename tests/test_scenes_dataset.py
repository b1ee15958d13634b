"""The built-in dataset: sizes, split hygiene, reproducibility, oracle-path sanity, commands."""

import subprocess
import sys

import numpy as np
import pytest

import scenes
from scenes.builtin import RXR_SEED_START, RXR_SPLIT, SPLIT_TAGS, VAL_UNSEEN_SEED_START, seed_of
from scenes.dataset import load_dataset
from scenes.episodes_gen import POSE_CLEARANCE_M, R2R_STYLE, RXR_STYLE, rooms_crossed
from scenes.navgrid import path_length_m
from scenes.rxr_instructions import WORDS_PER_S
from scenes.vlnce import write_episodes


@pytest.fixture(autouse=True)
def _cache(tmp_path, monkeypatch):
    monkeypatch.setenv("LEGNAV_CACHE", str(tmp_path / "cache"))


@pytest.mark.parametrize("split", ["val_unseen", "val_seen"])
def test_builtin_split_sizes(split):
    ds = scenes.load_dataset("builtin", split)
    assert not ds.rejected
    assert len(ds.scene_ids) >= 20
    for sid in ds.scene_ids:
        assert sum(e.scene_id == sid for e in ds.episodes) == 10
    assert len({e.episode_id for e in ds.episodes}) == len(ds.episodes)


def test_val_unseen_scenes_are_never_training_scenes():
    unseen = {seed_of(s) for s in load_dataset("builtin", "val_unseen").scene_ids}
    seen = {seed_of(s) for s in load_dataset("builtin", "val_seen").scene_ids}
    train = scenes.build_train_split(12, seed=5)
    train_seeds = {seed_of(s) for s in train.scene_ids}
    assert len(train.episodes) == 12
    assert min(unseen) >= VAL_UNSEEN_SEED_START > max(seen | train_seeds)
    assert train_seeds <= seen  # val_seen = new episodes in training scenes


def _check_oracle_paths(split, sweep, style=R2R_STYLE):
    ds = load_dataset("builtin", split)
    for ep in sweep(ds.episodes):
        scene = ds.scene(ep.scene_id)
        grid = scene.grid
        path = ep.reference_path[:, :2]
        assert np.allclose(path[0], ep.start_position[:2]) and np.allclose(path[-1], ep.goal.position[:2])
        for a, b in zip(path[:-1], path[1:], strict=True):
            assert grid.line_of_sight(a, b), f"{ep.episode_id}: reference path crosses an obstacle"
        geodesic = grid.geodesic_field(ep.goal.position).distance_m(ep.start_position)
        assert ep.geodesic_distance_m == pytest.approx(geodesic, rel=1e-3)
        assert path_length_m(path) == pytest.approx(geodesic, rel=0.03)
        assert style.min_geodesic_m <= ep.geodesic_distance_m <= style.max_geodesic_m
        assert rooms_crossed(scene, path) >= style.min_rooms, ep.episode_id
        assert np.allclose(ep.start_position[2], scene.floor_height_m)
        # the robot stands at the start and stops at the goal at any yaw without touching anything
        assert grid.clearance_at(ep.start_position) >= POSE_CLEARANCE_M, ep.episode_id
        assert grid.clearance_at(ep.goal.position) >= POSE_CLEARANCE_M, ep.episode_id


def test_val_unseen_reference_paths_are_collision_free_shortest_paths(sweep):
    _check_oracle_paths("val_unseen", sweep)


@pytest.mark.slow
def test_val_seen_reference_paths_are_collision_free_shortest_paths(sweep):
    _check_oracle_paths("val_seen", sweep)


def test_rxr_reference_paths_are_collision_free_shortest_paths_through_three_rooms(sweep):
    _check_oracle_paths(RXR_SPLIT, sweep, RXR_STYLE)


def test_builtin_rxr_split_has_twice_r2r_paths_and_long_timed_english_instructions():
    rxr = load_dataset("builtin", RXR_SPLIT)
    r2r = load_dataset("builtin", "val_unseen")
    assert not rxr.rejected and len(rxr.episodes) >= 40 and len(rxr.scene_ids) >= 10
    assert min(seed_of(s) for s in rxr.scene_ids) >= RXR_SEED_START
    mean_m = np.mean([e.geodesic_distance_m for e in rxr.episodes])
    r2r_mean_m = np.mean([e.geodesic_distance_m for e in r2r.episodes])
    assert 1.8 <= mean_m / r2r_mean_m <= 2.5
    for ep in rxr.episodes:
        words = ep.instruction.split()
        assert 60 <= len(words) <= 150, ep.episode_id
        assert ep.language == "en-US" and ep.instruction_id == ep.episode_id
        timed = ep.instruction_fields["timed_instruction"]
        assert [w["word"] for w in timed] == words
        starts = [w["start_time"] for w in timed]
        assert all(a < b for a, b in zip(starts, starts[1:], strict=False))
        assert all(w["start_time"] < w["end_time"] for w in timed)
        rate = len(words) / timed[-1]["end_time"]
        assert 0.7 * WORDS_PER_S < rate <= WORDS_PER_S
    # landmark-rich: most instructions name several coloured objects, each passed on its side
    assert (
        np.mean(
            [ep.instruction.count(" on your ") + ep.instruction.count(" to your ") for ep in rxr.episodes]
        )
        >= 2
    )


def test_shipped_rxr_episodes_are_what_the_recipe_builds():
    import json

    from scenes.builtin import RECIPE_PATH, RXR_EPISODES_PER_SCENE, split_episodes

    spec = json.loads(RECIPE_PATH.read_text())["splits"][RXR_SPLIT]
    shipped = load_dataset("builtin", RXR_SPLIT).episodes[:RXR_EPISODES_PER_SCENE]
    rebuilt = split_episodes(RXR_SPLIT, spec["scene_seeds"][:1], spec["episode_seed"], RXR_EPISODES_PER_SCENE)
    assert [e.instruction for e in shipped] == [e.instruction for e in rebuilt]
    assert [e.instruction_fields for e in shipped] == [e.instruction_fields for e in rebuilt]
    assert np.allclose(shipped[0].reference_path, rebuilt[0].reference_path)


def test_shipped_episodes_are_what_the_recipe_builds():
    from scenes.builtin import recipe, split_episodes

    spec = recipe([])["splits"]["val_unseen"]
    shipped = load_dataset("builtin", "val_unseen").episodes[:10]
    rebuilt = split_episodes("val_unseen", spec["scene_seeds"][:1], spec["episode_seed"], 10)
    for a, b in zip(shipped, rebuilt, strict=True):
        assert a.episode_id == b.episode_id and a.instruction == b.instruction
        assert np.allclose(a.start_position, b.start_position) and np.allclose(
            a.reference_path, b.reference_path
        )
    assert SPLIT_TAGS["val_unseen"] != SPLIT_TAGS["train"]


def test_instructions_vary_in_shape():
    eps = load_dataset("builtin", "val_unseen").episodes
    openings = {" ".join(e.instruction.split()[:2]) for e in eps}
    stops = {e.instruction.rsplit(",", 1)[-1].split(" the ")[0].strip() for e in eps}
    assert len(openings) >= 10 and len(stops) >= 4
    assert all(e.instruction.endswith(".") for e in eps)


def test_file_with_unknown_scene_rejects_that_episode(tmp_path):
    eps = load_dataset("builtin", "val_unseen").episodes[:3]
    bad = type(eps[1])(**{**eps[1].__dict__, "scene_id": "mp3d/nowhere.glb"})
    path = write_episodes(tmp_path / "mixed.json.gz", [eps[0], bad, eps[2]])
    ds = load_dataset(path)
    assert [e.episode_id for e in ds.episodes] == [eps[0].episode_id, eps[2].episode_id]
    assert ds.rejected[0].field == "scene_id" and "unknown scene" in ds.rejected[0].reason
    with_root = load_dataset(path, scene_root=tmp_path)
    assert len(with_root.rejected) == 3  # none of these scene files exist under that root


def test_commands_build_and_info(tmp_path):
    path = write_episodes(
        tmp_path / "few.json", load_dataset("builtin", "val_unseen").episodes[:10], "zup_wxyz"
    )
    info = scenes.commands.info(path)
    text = info.text
    assert info.usable
    assert "episodes: 10" in text and "geodesic distance" in text and "rejected: 0" in text
    summary = scenes.commands.build(path, splits=["val_unseen"])
    assert "10 episodes, 1 scenes" in summary
    assert list((tmp_path / "cache").rglob("*.glb"))


def test_importing_scenes_is_light():
    code = "import sys, scenes; print(any(m in sys.modules for m in ('mujoco', 'trimesh', 'scipy')))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"


def test_a_scene_id_the_dataset_does_not_have_is_an_input_error():
    from scenes.errors import InputError

    with pytest.raises(InputError, match="unknown scene 'nosuch'"):
        load_dataset("builtin", "val_seen").scene("nosuch")
