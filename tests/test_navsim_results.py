"""The run folder survives crashes: resume, torn last lines, refusal of a different configuration."""

import json

import pytest

from navsim.results import (
    EPISODES_FILE,
    RUN_FILE,
    STATUS_ERROR,
    STATUS_OK,
    ConfigMismatchError,
    RunStore,
    episode_key,
    load_run,
    read_episodes,
)

CONFIG = {"navigator": "oracle", "variants": ["dense"], "seed": 0, "loop": {"max_steps": 2500}}


def _record(episode_id, status=STATUS_OK, variant="dense"):
    return {
        "key": episode_key(variant, episode_id),
        "variant": variant,
        "episode_id": episode_id,
        "status": status,
        "metrics": {"success": True},
    }


def test_new_folder_writes_config_versions_and_seeds(tmp_path):
    store = RunStore(tmp_path / "run")
    store.open(CONFIG, seeds={"run": 0})
    body = json.loads((tmp_path / "run" / RUN_FILE).read_text())
    assert body["config"] == CONFIG and body["seeds"] == {"run": 0}
    assert "mujoco" in body["versions"] and "python" in body["versions"]


def test_resume_skips_finished_episodes_errors_included(tmp_path):
    store = RunStore(tmp_path)
    store.open(CONFIG)
    store.append(_record("1"))
    store.append(_record("2", STATUS_ERROR))
    again = RunStore(tmp_path)
    again.open(CONFIG)
    assert again.finished() == {"dense/1", "dense/2"}
    with pytest.raises(ValueError, match="already recorded"):
        again.append(_record("1"))


def test_resume_with_different_config_is_refused_naming_the_difference(tmp_path):
    RunStore(tmp_path).open(CONFIG)
    with pytest.raises(ConfigMismatchError, match=r"loop\.max_steps: 2500 in the folder, 100 now"):
        RunStore(tmp_path).open({**CONFIG, "loop": {"max_steps": 100}})


def test_torn_last_line_is_discarded_and_the_file_repaired(tmp_path):
    store = RunStore(tmp_path)
    store.open(CONFIG)
    store.append(_record("1"))
    with open(tmp_path / EPISODES_FILE, "a") as f:
        f.write('{"key": "dense/2", "variant": "de')  # killed mid-write
    again = RunStore(tmp_path)
    again.open(CONFIG)
    assert again.finished() == {"dense/1"}
    again.append(_record("2"))
    report = read_episodes(tmp_path / EPISODES_FILE)
    assert [r["episode_id"] for r in report.records] == ["1", "2"] and not report.skipped


def test_malformed_middle_line_is_reported_by_file_and_line_and_others_go_on(tmp_path):
    path = tmp_path / EPISODES_FILE
    good = json.dumps(_record("1"))
    path.write_text(
        good + "\n" + "not json\n" + json.dumps({"key": "dense/3"}) + "\n" + good.replace('"1"', '"4"') + "\n"
    )
    report = read_episodes(path)
    assert [r["episode_id"] for r in report.records] == ["1", "4"]
    assert any(f"{path}: line 2: not JSON" in s for s in report.skipped)
    assert any("line 3: missing field(s) variant, episode_id, status" in s for s in report.skipped)


def test_load_run_reads_without_writing(tmp_path):
    with pytest.raises(FileNotFoundError, match="not a run folder"):
        load_run(tmp_path)
    store = RunStore(tmp_path)
    store.open(CONFIG)
    store.append(_record("7"))
    run, records = load_run(tmp_path)
    assert run["config"] == CONFIG and records[0]["episode_id"] == "7"
