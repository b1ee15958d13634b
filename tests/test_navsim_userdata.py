"""A new user's own VLN-CE data through `navsim`: each mistake is one `navsim: error:` line naming the
file and field, exit status 2, no traceback, nothing written; the corrected command then runs."""

import json

import pytest

import navsim  # noqa: F401  (headless GL before mujoco loads)
import scenes
from navsim.cli import main
from navsim.cli.scenes import NO_USABLE_EPISODE_STATUS
from navsim.run.results import EPISODES_FILE, RUN_FILE
from tests.userdata_fixtures import (
    dataset_missing_scenes,
    habitat_record,
    run_navsim,
    user_dataset,
    write_episodes,
    write_room,
)

FAST = ("--episodes", "1", "--max-steps", "20", "--rerun", "off", "--navigator", "forward")


@pytest.fixture(autouse=True)
def _cache(tmp_path, monkeypatch):
    monkeypatch.setenv("LEGNAV_CACHE", str(tmp_path / "cache"))
    monkeypatch.delenv("NAVSIM_DEBUG", raising=False)


def _user_error(result, *fragments):
    """The user's view of a refused command: status 2, one or two lines, each fragment named."""
    assert result.returncode == 2, result.stderr
    assert "Traceback" not in result.stderr
    lines = [line for line in result.stderr.splitlines() if line.startswith("navsim: error:")]
    assert len(lines) == 1 and len(lines[0]) < 400, result.stderr
    for fragment in fragments:
        assert fragment in lines[0], (fragment, lines[0])


def _eval_args(episodes, scenes_dir, out, *extra):
    return [
        "eval",
        "--dataset",
        str(episodes),
        "--scenes-dir",
        str(scenes_dir),
        "--out",
        str(out),
        *FAST,
        *extra,
    ]


def test_a_file_without_its_convention_names_the_fix_and_the_corrected_rerun_succeeds(tmp_path, capsys):
    episodes, scenes_dir = user_dataset(tmp_path)
    out = tmp_path / "runs" / "mine"
    result = run_navsim(*_eval_args(episodes, scenes_dir, out), cwd=tmp_path)
    _user_error(result, str(episodes), "coordinate_convention", "pass --convention habitat or zup_wxyz")
    assert not out.exists() and not out.parent.exists(), "a refused start leaves nothing behind"
    assert main(_eval_args(episodes, scenes_dir, out, "--convention", "habitat")) == 0
    assert len((out / EPISODES_FILE).read_text().splitlines()) == 1
    assert json.loads((out / RUN_FILE).read_text())["config"]["dataset"]["convention"] == "habitat"


@pytest.mark.parametrize("kind", ["empty", "truncated", "random"])
def test_an_unreadable_scene_mesh_names_the_file_and_the_episode(tmp_path, capsys, kind):
    episodes, scenes_dir = user_dataset(tmp_path)
    glb = scenes_dir / "rooms" / "room.glb"
    good = glb.read_bytes()
    glb.write_bytes(
        {"empty": b"", "truncated": good[: len(good) // 2], "random": bytes(range(256)) * 8}[kind]
    )
    out = tmp_path / "out"
    if kind == "random":  # one of them as the user meets it, in a process of its own
        result = run_navsim(*_eval_args(episodes, scenes_dir, out, "--convention", "habitat"), cwd=tmp_path)
    else:
        result = _in_process(capsys, _eval_args(episodes, scenes_dir, out, "--convention", "habitat"))
    _user_error(result, str(glb), "episode 1", "scene 'rooms/room.glb'")
    assert not out.exists()


class _Result:
    def __init__(self, returncode, stderr):
        self.returncode, self.stderr = returncode, stderr


def _in_process(capsys, argv):
    capsys.readouterr()
    code = main(argv)
    return _Result(code, capsys.readouterr().err)


def test_an_obj_scene_needs_its_up_axis_and_a_wrong_one_is_refused_with_the_numbers(tmp_path, capsys):
    episodes, scenes_dir = user_dataset(tmp_path, "rooms/room.obj", file_up_axis="z")
    out = tmp_path / "out"
    args = _eval_args(episodes, scenes_dir, out, "--convention", "habitat")
    result = run_navsim(*args, cwd=tmp_path)
    _user_error(result, "room.obj", ".obj files do not say which axis is up", "pass --up-axis y or z")
    wrong = _in_process(capsys, [*args, "--up-axis", "y"])
    _user_error(
        wrong,
        "room.obj: no floor found with up axis 'y'",
        "at z = 3.00 m",
        "% of the mesh's area below it",
        "--up-axis z",
    )
    assert not out.exists()
    assert main([*args, "--up-axis", "z"]) == 0
    assert json.loads((out / RUN_FILE).read_text())["config"]["dataset"]["up_axis"] == "z"


def test_a_symlinked_scene_folder_is_followed(tmp_path):
    episodes, _ = user_dataset(tmp_path / "elsewhere")
    scenes_dir = tmp_path / "data" / "scene_datasets"
    scenes_dir.mkdir(parents=True)
    (scenes_dir / "rooms").symlink_to(tmp_path / "elsewhere" / "data" / "scene_datasets" / "rooms")
    out = tmp_path / "out"
    assert main(_eval_args(episodes, scenes_dir, out, "--convention", "habitat")) == 0
    assert json.loads((out / EPISODES_FILE).read_text().splitlines()[0])["status"] == "ok"


def test_an_episode_file_naming_a_path_out_of_the_root_has_no_loadable_episode(tmp_path, capsys):
    _, scenes_dir = user_dataset(tmp_path)
    episodes = write_episodes(
        tmp_path / "escape.json.gz", [habitat_record(7, "../secret.glb"), habitat_record(8, "/etc/x.glb")]
    )
    out = tmp_path / "out"
    result = run_navsim(*_eval_args(episodes, scenes_dir, out, "--convention", "habitat"), cwd=tmp_path)
    _user_error(
        result,
        "escape.json.gz",
        "no loadable episode (2 rejected for 2 reasons",
        "episode 7",
        "field 'scene_id'",
    )
    assert "climbs out" in result.stderr and not out.exists()


def test_some_rejected_records_are_listed_and_the_rest_run(tmp_path, caplog):
    episodes, scenes_dir = user_dataset(tmp_path)
    bad = habitat_record(2, "rooms/room.glb")
    bad["start_rotation"] = [0, 0, 1]
    write_episodes(episodes, [habitat_record(1, "rooms/room.glb"), bad])
    assert (
        main(_eval_args(episodes, scenes_dir, tmp_path / "out", "--convention", "habitat", "--episodes", "2"))
        == 0
    )
    assert f"left out: {episodes}: episode 2: field 'start_rotation'" in caplog.text


def test_a_record_error_names_the_field_path(tmp_path):
    episodes, scenes_dir = user_dataset(tmp_path)
    bad = habitat_record(2, "rooms/room.glb")
    bad["goals"][0]["position"][1] = "0.0"
    write_episodes(episodes, [habitat_record(1, "rooms/room.glb"), bad])
    ds = scenes.load_dataset(episodes, scene_root=scenes_dir, convention="habitat")
    (rejected,) = ds.rejected
    assert (rejected.episode_id, rejected.field) == ("2", "goals[0].position[1]")
    assert "valid number, got '0.0'" in rejected.reason


@pytest.mark.parametrize(
    "argv_tail, fragments",
    [
        (("--dataset", "nowhere.json.gz"), ("nowhere.json.gz", "no such file")),
        (("--variants", "dense,wanda-3:2"), ("variant 'wanda-3:2'",)),
        (("--variants", "magnitude-2:4"), ("variant 'magnitude-2:4'", "has no model to compress")),
        (("--episode-ids", "1,nope"), ("no episode(s) nope",)),
        (("--workers", "0"), ("workers must be >= 1",)),
        (("--rerun", "connect"), ("needs a URL",)),
        (("--episodes", "2", "--episode-ids", "3"), ("exclude each other",)),
        (("--address", "ray://127.0.0.1:1"), ("needs backend ray",)),
        (("--rerun", "off", "save"), ("--rerun off takes nothing after it",)),
        (("--scenes-dir", "data"), ("the built-in dataset builds its own apartments",)),
        (("--dataset", "mine.json", "--split", "val_seen"), ("mine.json is one split already",)),
    ],
)
def test_option_mistakes_are_one_line_and_write_nothing(tmp_path, capsys, argv_tail, fragments):
    out = tmp_path / "out"
    result = _in_process(capsys, ["eval", "--navigator", "forward", "--out", str(out), *argv_tail])
    _user_error(result, *fragments)
    assert not out.exists()


def test_an_output_path_that_is_a_file_is_refused_before_running(tmp_path, capsys):
    (tmp_path / "taken").write_text("")
    result = _in_process(capsys, ["eval", "--navigator", "forward", "--out", str(tmp_path / "taken" / "run")])
    _user_error(result, "taken", "is a file")


def test_debug_shows_the_traceback(tmp_path):
    result = run_navsim(
        "eval", "--navigator", "orcale", "--out", "x", cwd=tmp_path, env={"NAVSIM_DEBUG": "1"}
    )
    assert result.returncode == 1 and "Traceback" in result.stderr and "NavigatorSpecError" in result.stderr
    assert not (tmp_path / "x").exists()


def test_eval_exits_non_zero_when_every_episode_failed_and_names_the_first_error(tmp_path, capsys):
    out = tmp_path / "out"
    code = main(
        ["eval", "--navigator", "http://127.0.0.1:9", "--episodes", "1", "--rerun", "off", "--out", str(out)]
    )
    err = capsys.readouterr().err
    assert code == 1
    assert "first error: dense/1 (scene apt_1000000): NavigatorUnreachable" in err
    assert "every episode failed (1)" in err


def test_scenes_info_takes_the_file_positionally_and_labels_it_by_its_name(tmp_path):
    episodes, scenes_dir = user_dataset(tmp_path)
    result = run_navsim(
        "scenes",
        "info",
        str(episodes),
        "--scenes-dir",
        str(scenes_dir),
        "--convention",
        "habitat",
        cwd=tmp_path,
    )
    assert result.returncode == 0, result.stderr
    first = result.stdout.splitlines()[0]
    assert first == str(episodes) and "[val_unseen]" not in result.stdout
    assert "episodes: 1   scenes: 1   rejected: 0" in result.stdout


def test_load_mesh_scene_is_exported_from_scenes(tmp_path):
    scene = scenes.load_mesh_scene(write_room(tmp_path / "room.ply", "z"), up_axis="z")
    assert scene.floor_height_m == pytest.approx(0.0, abs=1e-6)


def test_the_up_axis_is_part_of_a_runs_identity_only_when_set():
    from navsim.run.sources import DatasetSpec
    from navsim.run.spec import EvalSpec

    assert "up_axis" not in EvalSpec().identity()["dataset"]
    assert EvalSpec(dataset=DatasetSpec("f.json", up_axis="z")).identity()["dataset"]["up_axis"] == "z"


def test_a_refused_bind_address_is_one_line(tmp_path, capsys):
    result = _in_process(capsys, ["serve", "--host", "0.0.0.0", "--runs-dir", str(tmp_path / "svc")])
    _user_error(result, "binding to 0.0.0.0 (beyond loopback) needs a token")


def test_debug_after_the_command_raises_the_error_itself(tmp_path):
    from vla_bridge.errors import NavigatorSpecError

    with pytest.raises(NavigatorSpecError, match="orcale"):
        main(["eval", "--navigator", "orcale", "--out", str(tmp_path / "x"), "--debug"])


def test_scenes_build_takes_the_file_positionally_and_builds_it_once(tmp_path, capsys):
    episodes, scenes_dir = user_dataset(tmp_path, "rooms/room.ply", file_up_axis="z")
    argv = ["scenes", "build", str(episodes), "--scenes-dir", str(scenes_dir), "--convention", "habitat"]
    assert main([*argv, "--up-axis", "z"]) == 0
    out = capsys.readouterr().out
    assert out.startswith(f"{episodes}: 1 episodes, 1 scenes built") and out.count("scenes built") == 1


MISSING = {"mp3d/aaa/aaa.glb": 4, "mp3d/bbb/bbb.glb": 2}


def _scenes_info(capsys, episodes, scenes_dir, *extra):
    argv = ["scenes", "info", str(episodes), "--scenes-dir", str(scenes_dir), "--convention", "habitat"]
    status = main([*argv, *extra])
    return status, capsys.readouterr().out


def test_scenes_info_says_each_missing_scene_once_and_fails_when_no_episode_is_usable(tmp_path, capsys):
    episodes, scenes_dir = dataset_missing_scenes(tmp_path, MISSING)
    status, out = _scenes_info(capsys, episodes, scenes_dir)
    assert status == NO_USABLE_EPISODE_STATUS != 0
    rejected = [line for line in out.splitlines() if line.startswith("  rejected:")]
    assert rejected == [
        f"  rejected: {episodes}: field 'scene_id': unknown scene 'mp3d/aaa/aaa.glb': no such file "
        f"{scenes_dir.absolute() / 'mp3d/aaa/aaa.glb'} (4 episodes: 1, 2, 3, ...)",
        f"  rejected: {episodes}: field 'scene_id': unknown scene 'mp3d/bbb/bbb.glb': no such file "
        f"{scenes_dir.absolute() / 'mp3d/bbb/bbb.glb'} (2 episodes: 5, 6)",
    ]
    assert "no usable episode" in out


def test_scenes_info_verbose_lists_every_rejected_episode_and_a_usable_file_exits_0(tmp_path, capsys):
    episodes, scenes_dir = dataset_missing_scenes(tmp_path, MISSING, present="rooms/room.glb")
    status, out = _scenes_info(capsys, episodes, scenes_dir, "--verbose")
    assert status == 0
    assert "episodes: 1   scenes: 1   rejected: 6" in out
    rejected = [line for line in out.splitlines() if line.startswith("  rejected:")]
    assert [line.split(": episode ")[1].split(":")[0] for line in rejected] == ["1", "2", "3", "4", "5", "6"]
    assert all("field 'scene_id': unknown scene 'mp3d/" in line for line in rejected)


def test_eval_start_check_groups_the_missing_scenes_before_refusing(tmp_path, capsys, caplog):
    episodes, scenes_dir = dataset_missing_scenes(tmp_path, MISSING)
    out = tmp_path / "out"
    status = main(_eval_args(episodes, scenes_dir, out, "--convention", "habitat"))
    assert status == 2 and not out.exists()
    left_out = [m for m in caplog.messages if m.startswith("left out:")]
    assert len(left_out) == 2
    assert "unknown scene 'mp3d/aaa/aaa.glb'" in left_out[0] and "(4 episodes: 1, 2, 3, ...)" in left_out[0]
    assert "unknown scene 'mp3d/bbb/bbb.glb'" in left_out[1] and "(2 episodes: 5, 6)" in left_out[1]
    (error,) = [line for line in capsys.readouterr().err.splitlines() if line.startswith("navsim: error:")]
    assert "no loadable episode (6 rejected for 2 reasons, listed above)" in error
