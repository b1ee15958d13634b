"""VLN-CE episode files: round trips, conventions, every bad-input case and path escapes."""

import copy
import gzip
import json
import math

import numpy as np
import pytest

from scenes.episode import Episode, Goal
from scenes.vlnce import (
    CONVENTION_FIELD,
    EpisodeFormatError,
    read_episodes,
    resolve_scene_path,
    write_episodes,
)


def _habitat_record(episode_id=7):
    # Habitat y-up: the agent stands at height y = 0.1, faces -x (a quarter turn left about +y)
    s = math.sin(math.pi / 4)
    return {
        "episode_id": episode_id,
        "trajectory_id": 4,
        "scene_id": "mp3d/abc/abc.glb",
        "start_position": [1.0, 0.1, -2.0],
        "start_rotation": [0.0, s, 0.0, s],
        "info": {"geodesic_distance": 5.5},
        "goals": [{"position": [4.0, 0.1, -6.0], "radius": 3.0}],
        "instruction": {"instruction_text": "Walk to the sofa.", "instruction_tokens": [3, 9, 2]},
        "reference_path": [[1.0, 0.1, -2.0], [4.0, 0.1, -2.0], [4.0, 0.1, -6.0]],
    }


def _write(path, records, convention=None):
    doc = {"episodes": records, "instruction_vocab": {"word_list": []}}
    if convention:
        doc[CONVENTION_FIELD] = convention
    data = json.dumps(doc).encode()
    path.write_bytes(gzip.compress(data) if path.name.endswith(".gz") else data)
    return path


def test_habitat_file_converts_to_mujoco_z_up(tmp_path):
    f = read_episodes(_write(tmp_path / "e.json.gz", [_habitat_record()]), convention="habitat")
    (ep,) = f.episodes
    assert ep.episode_id == "7" and ep.trajectory_id == 4
    assert ep.start_position == pytest.approx([1.0, 2.0, 0.1])
    assert ep.goal.position == pytest.approx([4.0, 6.0, 0.1])
    # Habitat forward is -z; a +90 deg turn about +y faces -x in Habitat, which is -x in MuJoCo: yaw pi
    assert abs(math.remainder(ep.start_yaw_rad - math.pi, 2 * math.pi)) < 1e-9
    assert ep.reference_path[-1] == pytest.approx([4.0, 6.0, 0.1])
    assert ep.geodesic_distance_m == 5.5 and ep.instruction == "Walk to the sofa."


def test_identity_rotation_faces_minus_z_habitat_which_is_plus_y_mujoco(tmp_path):
    rec = _habitat_record()
    rec["start_rotation"] = [0.0, 0.0, 0.0, 1.0]
    (ep,) = read_episodes(_write(tmp_path / "e.json", [rec]), convention="habitat").episodes
    assert ep.start_yaw_rad == pytest.approx(math.pi / 2)


def test_round_trip_keeps_every_field_and_names_the_convention(tmp_path):
    src = _write(tmp_path / "in.json.gz", [_habitat_record(1), _habitat_record(2)])
    first = read_episodes(src, convention="habitat")
    out = write_episodes(tmp_path / "out.json.gz", first.episodes, "habitat")
    doc = json.loads(gzip.decompress(out.read_bytes()))
    assert doc[CONVENTION_FIELD] == "habitat"
    rec = doc["episodes"][0]
    orig = _habitat_record(1)
    for key in ("episode_id", "trajectory_id", "scene_id", "info", "instruction"):
        assert rec[key] == orig[key]
    for key in ("start_position", "start_rotation", "reference_path"):
        assert np.allclose(rec[key], orig[key], atol=1e-12)
    assert np.allclose(rec["goals"][0]["position"], orig["goals"][0]["position"])
    assert rec["goals"][0]["radius"] == 3.0
    second = read_episodes(out)  # the convention comes from the file now
    for a, b in zip(first.episodes, second.episodes, strict=True):
        assert a.episode_id == b.episode_id and a.instruction == b.instruction
        assert np.allclose(a.start_position, b.start_position)
        assert abs(math.remainder(a.start_yaw_rad - b.start_yaw_rad, 2 * math.pi)) < 1e-12
        assert np.allclose(a.reference_path, b.reference_path)


def test_zup_wxyz_round_trip(tmp_path):
    ep = Episode(
        episode_id="3",
        scene_id="s.glb",
        start_position=np.array([1.0, 2.0, 0.0]),
        start_yaw_rad=0.7,
        goals=(Goal(np.array([3.0, 4.0, 0.0]), 2.0),),
        reference_path=np.array([[1.0, 2.0, 0.0], [3.0, 4.0, 0.0]]),
        instruction="go",
        geodesic_distance_m=2.83,
    )
    path = write_episodes(tmp_path / "z.json", [ep], "zup_wxyz")
    rec = json.loads(path.read_text())["episodes"][0]
    assert rec["start_rotation"] == pytest.approx([math.cos(0.35), 0.0, 0.0, math.sin(0.35)])
    (back,) = read_episodes(path).episodes
    assert back.start_position == pytest.approx(ep.start_position)
    assert back.start_yaw_rad == pytest.approx(0.7)
    assert back.goal.radius_m == 2.0


def test_convention_is_never_guessed(tmp_path):
    path = _write(tmp_path / "e.json", [_habitat_record()])
    with pytest.raises(EpisodeFormatError, match=CONVENTION_FIELD) as err:
        read_episodes(path)
    assert str(err.value).endswith("pass convention='habitat' or 'zup_wxyz'")
    assert err.value.cli_message().endswith("pass --convention habitat or zup_wxyz")
    declared = _write(tmp_path / "d.json", [_habitat_record()], convention="habitat")
    with pytest.raises(EpisodeFormatError, match="the file says 'habitat'"):
        read_episodes(declared, convention="zup_wxyz")


def _broken(mutate):
    rec = _habitat_record(42)
    mutate(rec)
    return rec


BAD_CASES = {
    "missing start_position": (lambda r: r.pop("start_position"), "start_position", "missing"),
    "missing goal position": (lambda r: r["goals"][0].pop("position"), "goals[0].position", "missing"),
    "missing instruction text": (
        lambda r: r["instruction"].pop("instruction_text"),
        "instruction.instruction_text",
        "missing",
    ),
    "missing geodesic": (lambda r: r["info"].pop("geodesic_distance"), "info.geodesic_distance", "missing"),
    "wrong type position": (
        lambda r: r.__setitem__("start_position", "1,2,3"),
        "start_position",
        "Input should be a valid list, got '1,2,3'",
    ),
    "wrong type coordinate": (
        lambda r: r["start_position"].__setitem__(1, "0.1"),
        "start_position[1]",
        "Input should be a valid number, got '0.1'",
    ),
    "wrong length": (
        lambda r: r["start_rotation"].pop(),
        "start_rotation",
        "List should have at least 4 items, not 3",
    ),
    "wrong type goals": (
        lambda r: r.__setitem__("goals", {"position": [0, 0, 0]}),
        "goals",
        "Input should be a valid list",
    ),
    "wrong type id": (
        lambda r: r.__setitem__("episode_id", [1]),
        "episode_id",
        "expected an int or a string",
    ),
    "nan coordinate": (
        lambda r: r["goals"][0]["position"].__setitem__(0, float("nan")),
        "goals[0].position[0]",
        "Input should be a finite number, got nan",
    ),
    "inf coordinate": (
        lambda r: r["reference_path"][1].__setitem__(2, float("inf")),
        "reference_path[1][2]",
        "Input should be a finite number, got inf",
    ),
    "empty goals": (lambda r: r.__setitem__("goals", []), "goals", "List should have at least 1 item, not 0"),
    "negative radius": (
        lambda r: r["goals"][0].__setitem__("radius", -1.0),
        "goals[0].radius",
        "greater than 0",
    ),
    "zero quaternion": (lambda r: r.__setitem__("start_rotation", [0, 0, 0, 0]), "start_rotation", "zero"),
    "bool id": (lambda r: r.__setitem__("episode_id", True), "episode_id", "expected an int or a string"),
    "empty scene id": (lambda r: r.__setitem__("scene_id", ""), "scene_id", "at least 1 character"),
    "string trajectory": (lambda r: r.__setitem__("trajectory_id", "4"), "trajectory_id", "valid integer"),
}


@pytest.mark.parametrize("case", sorted(BAD_CASES))
def test_bad_record_error_names_file_episode_and_field(tmp_path, case):
    mutate, field, reason = BAD_CASES[case]
    path = _write(tmp_path / "bad.json", [_broken(mutate)], convention="habitat")
    with pytest.raises(EpisodeFormatError) as err:
        read_episodes(path)
    msg = str(err.value)
    label = "episode #0" if field == "episode_id" else "episode 42"  # an unreadable id: its index
    assert str(path) in msg and label in msg and f"'{field}'" in msg and reason in msg
    assert err.value.rejected.field == field


def test_collect_keeps_good_episodes_and_reports_each_bad_one(tmp_path):
    records = [_habitat_record(1), _broken(lambda r: r.__setitem__("goals", [])), _habitat_record(3), "junk"]
    path = _write(tmp_path / "mixed.json.gz", records, convention="habitat")
    f = read_episodes(path, on_error="collect")
    assert [e.episode_id for e in f.episodes] == ["1", "3"]
    assert [(r.episode_id, r.field) for r in f.rejected] == [("42", "goals"), ("#3", "episode")]


def test_a_repeated_episode_id_is_rejected_naming_the_first_record(tmp_path):
    records = [_habitat_record(1), _habitat_record(2), _habitat_record("1"), _habitat_record(3)]
    path = _write(tmp_path / "repeats.json", records, convention="habitat")
    f = read_episodes(path, on_error="collect")
    assert [e.episode_id for e in f.episodes] == ["1", "2", "3"]
    assert [(r.episode_id, r.field, r.reason) for r in f.rejected] == [
        ("1", "episode_id", "repeats the id of record #0")
    ]
    with pytest.raises(EpisodeFormatError, match=r"repeats\.json: episode 1: field 'episode_id': repeats"):
        read_episodes(path)


def test_unknown_scene_is_rejected(tmp_path):
    path = _write(tmp_path / "e.json", [_habitat_record(5)], convention="habitat")

    def check(scene_id):
        return f"unknown scene {scene_id!r}"

    f = read_episodes(path, on_error="collect", scene_check=check)
    assert not f.episodes
    assert f.rejected[0].field == "scene_id" and "unknown scene" in f.rejected[0].reason


def test_unreadable_file_is_named(tmp_path):
    path = tmp_path / "broken.json.gz"
    path.write_bytes(b"not gzip")
    with pytest.raises(EpisodeFormatError, match="broken.json.gz"):
        read_episodes(path, convention="habitat")
    with pytest.raises(EpisodeFormatError, match="nowhere.json: no such file$"):
        read_episodes(tmp_path / "nowhere.json", convention="habitat")
    top = tmp_path / "top.json"
    top.write_text("[1, 2]")
    with pytest.raises(EpisodeFormatError, match="'episodes'"):
        read_episodes(top, convention="habitat")


@pytest.mark.parametrize(
    "scene_id", ["../outside.glb", "a/../../outside.glb", "/etc/passwd", "a/../../../x", "a/../b/x.glb"]
)
def test_scene_ids_that_climb_out_or_are_absolute_are_refused(tmp_path, scene_id):
    root = tmp_path / "scenes"
    root.mkdir()
    with pytest.raises(ValueError, match="climbs out|absolute"):
        resolve_scene_path(root, scene_id)


def test_symlinks_the_user_made_inside_the_root_are_followed(tmp_path):
    root = tmp_path / "scene_datasets"
    (tmp_path / "mp3d_data" / "abc").mkdir(parents=True)
    (tmp_path / "mp3d_data" / "abc" / "abc.glb").write_bytes(b"x")
    root.mkdir()
    (root / "mp3d").symlink_to(tmp_path / "mp3d_data")
    path = resolve_scene_path(root, "mp3d/abc/abc.glb")
    assert path.read_bytes() == b"x" and path.resolve() == (tmp_path / "mp3d_data/abc/abc.glb").resolve()


def test_record_is_not_mutated_by_reading(tmp_path):
    rec = _habitat_record()
    before = copy.deepcopy(rec)
    read_episodes(_write(tmp_path / "e.json", [rec]), convention="habitat")
    assert rec == before


def test_a_gzipped_file_is_read_by_its_content_whatever_its_name(tmp_path):
    plain = _write(tmp_path / "e.json", [_habitat_record()])
    named_json = tmp_path / "gzipped.json"
    named_json.write_bytes(gzip.compress(plain.read_bytes()))
    assert [e.episode_id for e in read_episodes(named_json, convention="habitat").episodes] == ["7"]
