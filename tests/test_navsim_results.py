"""The run folder survives crashes: resume, torn last lines, refusal of a different configuration."""

import json
import os
import subprocess
import sys
import threading
from contextlib import contextmanager

import pytest

from navsim.run.results import (
    EPISODES_FILE,
    INFRASTRUCTURE,
    RUN_FILE,
    STATUS_ERROR,
    STATUS_OK,
    VARIANTS_DIR,
    ConfigMismatchError,
    RunLockedError,
    RunStore,
    episode_key,
    load_run,
    read_episodes,
    run_lock,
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
    store = RunStore(tmp_path)
    store.open(CONFIG)
    store.append(_record("1", STATUS_ERROR))
    with pytest.raises(ConfigMismatchError, match=r"loop\.max_steps: 2500 in the folder, 100 now"):
        RunStore(tmp_path).open({**CONFIG, "loop": {"max_steps": 100}})


def test_a_folder_whose_run_recorded_nothing_is_taken_over_with_its_cached_variants_dropped(tmp_path):
    RunStore(tmp_path).open(CONFIG)  # the run then failed before its first episode
    stale = tmp_path / VARIANTS_DIR / "wanda-2_4.safetensors"
    stale.parent.mkdir()
    stale.write_bytes(b"weights of the old navigator")
    fixed = {**CONFIG, "navigator": "forward"}
    RunStore(tmp_path).open(fixed)
    assert json.loads((tmp_path / RUN_FILE).read_text())["config"] == fixed
    assert not stale.exists()


def test_an_infrastructure_error_is_not_finished_for_a_resume(tmp_path):
    store = RunStore(tmp_path)
    store.open(CONFIG)
    store.append({**_record("1", STATUS_ERROR), "error": {"type": "FatalError", INFRASTRUCTURE: True}})
    store.append({**_record("2", STATUS_ERROR), "error": {"type": "NavigatorError"}})
    again = RunStore(tmp_path)
    again.open(CONFIG)
    assert again.finished() == {"dense/2"} and again.errored() == {"dense/1", "dense/2"}


def test_a_folder_with_fidelity_records_is_not_taken_over(tmp_path):
    store = RunStore(tmp_path)
    store.open(CONFIG)
    store.fidelity.append(_record("floor-1"))
    with pytest.raises(ConfigMismatchError, match="navigator: 'oracle' in the folder"):
        RunStore(tmp_path).open({**CONFIG, "navigator": "forward"})


def test_an_infrastructure_error_of_the_fidelity_stage_is_run_again_on_resume(tmp_path):
    store = RunStore(tmp_path)
    store.open(CONFIG)
    store.append(_record("1"))
    no_gl = {"type": "FatalError", INFRASTRUCTURE: True}
    store.fidelity.append({**_record("1", STATUS_ERROR), "error": no_gl})
    again = RunStore(tmp_path)
    again.open(CONFIG)
    assert again.fidelity.finished() == set() and again.finished() == {"dense/1"}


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
        good + "\n" + "not json\n" + json.dumps({"key": "dense/3"}) + "\n" + json.dumps(_record("4")) + "\n"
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


@contextmanager
def held_by_another_process(folder):
    """A child process that holds the folder's lock until its stdin closes; yields its pid."""
    code = (
        "import sys\nfrom navsim.run.results import run_lock\n"
        "with run_lock(sys.argv[1]):\n    print('held', flush=True)\n    sys.stdin.read()"
    )
    child = subprocess.Popen(
        [sys.executable, "-c", code, str(folder)], stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True
    )
    try:
        assert child.stdout.readline().strip() == "held"
        yield child.pid
    finally:
        child.stdin.close()
        child.wait(timeout=30)


def test_a_folder_held_by_another_process_is_refused_naming_its_pid(tmp_path):
    folder = tmp_path / "run"
    with held_by_another_process(folder) as pid:
        with pytest.raises(RunLockedError) as refused, run_lock(folder):
            pass
        assert f"pid {pid})" in str(refused.value) and str(folder) in str(refused.value)
    with run_lock(tmp_path / "run"):  # released when the holder ends
        assert (tmp_path / "run" / ".lock").read_text().strip() == str(os.getpid())


def test_the_lock_is_reentrant_in_its_thread_and_refused_to_another(tmp_path):
    failures = []

    def other_thread():
        try:
            with run_lock(tmp_path):
                pass
        except RunLockedError as exc:
            failures.append(exc)

    with run_lock(tmp_path):
        with run_lock(tmp_path):  # the service's job holds it, then run_eval takes it again
            pass
        thread = threading.Thread(target=other_thread)
        thread.start()
        thread.join()
    assert len(failures) == 1
    with run_lock(tmp_path):  # the nested release did not drop the outer hold, the outer one did
        pass


def test_a_repeated_record_is_skipped_and_reported_with_its_first_line(tmp_path):
    path = tmp_path / EPISODES_FILE
    first, second = json.dumps(_record("a")), json.dumps(_record("b"))
    path.write_text(f"{first}\n{second}\n{first}\n")
    report = read_episodes(path)
    assert [r["episode_id"] for r in report.records] == ["a", "b"]
    assert report.skipped == [f"{path}: line 3: episode dense/a repeats line 1"]
