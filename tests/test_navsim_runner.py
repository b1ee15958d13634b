"""Batch runs on the built-in dataset: records, resume, refusal, errors apart, SIGKILL safety, Ray."""

import dataclasses
import json
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from navsim.engine.episode import LoopConfig
from navsim.engine.metrics import RATE_METRICS, TIMING_METRICS
from navsim.run import backends
from navsim.run import spec as run_spec
from navsim.run import task as run_task
from navsim.run.results import EPISODES_FILE, SUMMARY_FILE, ConfigMismatchError, read_episodes
from navsim.run.runner import RunFailedError, run_eval, run_order
from navsim.run.sources import DatasetSpec, load_episodes
from navsim.run.spec import EvalSpec
from scenes.errors import InputError
from tests.navsim_fixtures import episode
from tests.processes import alive, children_of

ROOT = Path(__file__).resolve().parents[1]
SHORT = LoopConfig(max_steps=100)  # 2 s episodes: the tests check bookkeeping, not navigation


def _spec(out, **kw):
    return EvalSpec(
        **{"navigator": "forward", "episodes": 2, "rerun": "off", "loop": SHORT, "out": str(out), **kw}
    )


def test_batch_writes_one_record_per_episode_and_resumes_without_rerunning(tmp_path):
    seen = []
    summary = run_eval(_spec(tmp_path), progress=seen.append)
    assert (summary.ran, summary.skipped, summary.episodes, summary.errors) == (2, 0, 2, 0)
    assert [p.done for p in seen] == [1, 2] and seen[-1].total == 2
    dense = json.loads((tmp_path / SUMMARY_FILE).read_text())["variants"]["dense"]
    assert dense["episodes"] == 2 and dense["errors"] == 0
    assert all(name in dense for name in RATE_METRICS) and dense["success"]["n"] == 2
    records = read_episodes(tmp_path / EPISODES_FILE).records
    assert all(r["result"]["timings"]["world_s"] > 0 for r in records)  # assembly and settling, apart
    before = (tmp_path / EPISODES_FILE).read_bytes()
    again = run_eval(_spec(tmp_path))
    assert (again.ran, again.skipped, again.episodes) == (0, 2, 2)
    assert (tmp_path / EPISODES_FILE).read_bytes() == before


def test_resume_with_another_configuration_is_refused(tmp_path):
    run_eval(_spec(tmp_path, episodes=1))
    with pytest.raises(ConfigMismatchError, match="navigator: 'forward' in the folder, 'random' now"):
        run_eval(_spec(tmp_path, episodes=1, navigator="random"))
    run_eval(_spec(tmp_path, episodes=1, workers=2, rerun="save"))  # where and how it runs may change


def test_navigator_errors_are_recorded_apart_and_a_run_where_all_failed_raises(tmp_path):
    failed = r"every episode failed \(2\); first: dense/1 .*NavigatorUnreachable"
    with pytest.raises(RunFailedError, match=failed) as e:
        run_eval(_spec(tmp_path, navigator="http://127.0.0.1:9"))  # nothing listens on port 9
    summary = e.value.summary
    assert summary.episodes == 2 and summary.errors == 2
    records = read_episodes(tmp_path / EPISODES_FILE).records
    assert {r["status"] for r in records} == {"error"}
    assert all(r["error"]["message"] and r["error"]["traceback"] for r in records)
    dense = summary.variants["dense"]
    assert dense["episodes"] == 0 and dense["errors"] == 2 and dense["success"]["n"] == 0
    assert json.loads((tmp_path / SUMMARY_FILE).read_text())["errors"] == 2


def test_the_python_api_renders_headless_without_the_callers_opengl_choice(tmp_path):
    """The documented call, in a process that chose no OpenGL backend and has no display."""
    code = (
        "from navsim.engine.episode import LoopConfig\n"
        "from navsim.run.runner import run_eval\nfrom navsim.run.spec import EvalSpec\n"
        "spec = EvalSpec(navigator='forward', episodes=1, rerun='off', loop=LoopConfig(max_steps=20),\n"
        f"    out={str(tmp_path)!r})\n"
        "summary = run_eval(spec)\n"
        "print(summary.errors, summary.variants['dense']['episodes'])\n"
    )
    unset = ("MUJOCO_GL", "PYOPENGL_PLATFORM", "DISPLAY", "WAYLAND_DISPLAY")
    env = {k: v for k, v in os.environ.items() if k not in unset}
    env["PYTHONPATH"] = os.pathsep.join(sys.path)
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, cwd=ROOT)
    assert out.returncode == 0 and out.stdout.split() == ["0", "1"], out.stderr[-2000:]


def test_mujoco_imported_before_the_choice_is_refused_at_the_start_naming_the_fix(tmp_path, monkeypatch):
    import mujoco

    monkeypatch.setattr(mujoco.GLContext, "__module__", "mujoco.glfw")  # as if imported with no choice
    for name in ("DISPLAY", "WAYLAND_DISPLAY"):
        monkeypatch.delenv(name, raising=False)
    with pytest.raises(InputError, match="set MUJOCO_GL=egl"):
        run_eval(_spec(tmp_path / "run", episodes=1))
    assert not (tmp_path / "run").exists()


def test_same_configuration_gives_the_same_metrics_inline_and_in_workers(tmp_path):
    a = run_eval(_spec(tmp_path / "a", navigator="random:3"))
    b = run_eval(_spec(tmp_path / "b", navigator="random:3", workers=2))
    assert a.errors == b.errors == 0

    def metrics(folder):
        out = {}
        for r in read_episodes(folder / EPISODES_FILE).records:
            out[r["key"]] = {k: v for k, v in r["result"]["metrics"].items() if k not in TIMING_METRICS}
        return out

    assert metrics(tmp_path / "a") == metrics(tmp_path / "b")


def test_a_recording_workers_first_episode_reports_its_memory_with_rerun_resident_as_the_later_ones(tmp_path):
    """rerun (about 75 MB) is imported before a recording worker's first episode, not after it: every
    episode's peak memory then counts it, and the workers' first episodes do not stand out."""
    summary = run_eval(_spec(tmp_path, episodes=4, workers=2, rerun="save"))
    assert summary.errors == 0
    peaks = [r["result"]["metrics"]["peak_rss_mb"] for r in read_episodes(tmp_path / EPISODES_FILE).records]
    assert max(peaks) - min(peaks) < 45, peaks


def test_workers_take_each_scenes_episodes_longest_first_and_one_worker_the_splits_order():
    def ep(episode_id, scene_id, length_m):
        return dataclasses.replace(
            episode((0, 0), 0.0, (1, 0), episode_id, scene_id), geodesic_distance_m=length_m
        )

    split = [ep("1", "b", 3.0), ep("2", "b", 9.0), ep("3", "a", 5.0), ep("4", "b", math.nan)]
    split.append(ep("5", "a", 7.0))

    def ids(episodes):
        return [e.episode_id for e in episodes]

    assert ids(run_order(split, workers=2)) == ["2", "1", "4", "5", "3"]  # b first, as in the split
    assert ids(run_order(split, workers=1)) == ["1", "2", "3", "4", "5"]


def test_workers_that_fill_the_cores_render_without_mesas_own_threads(monkeypatch):
    monkeypatch.delenv("LP_NUM_THREADS", raising=False)
    monkeypatch.setattr(backends, "_cores", lambda: 4)
    assert backends.worker_environ(4)["LP_NUM_THREADS"] == "0"
    assert "LP_NUM_THREADS" not in backends.worker_environ(2)  # spare cores: Mesa's threads use them
    monkeypatch.setenv("LP_NUM_THREADS", "3")
    assert backends.worker_environ(8)["LP_NUM_THREADS"] == "3"  # the user's choice


def _lines(path: Path) -> list[bytes]:
    return [line for line in path.read_bytes().split(b"\n")[:-1] if line]


@pytest.mark.slow
def test_sigkill_mid_batch_then_rerun_records_every_episode_exactly_once(tmp_path):
    out = tmp_path / "run"
    cmd = [sys.executable, "-m", "navsim", "eval", "--navigator", "forward", "--episodes", "6",
           "--workers", "2", "--max-steps", "150", "--rerun", "off", "--out", str(out)]  # fmt: skip
    proc = subprocess.Popen(cmd, start_new_session=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    episodes = out / EPISODES_FILE
    deadline = time.monotonic() + 300
    while time.monotonic() < deadline and (not episodes.exists() or len(_lines(episodes)) < 2):
        time.sleep(0.2)
    os.killpg(proc.pid, signal.SIGKILL)  # the CLI and its spawned workers, mid-batch
    proc.wait()
    finished = _lines(episodes)
    assert 2 <= len(finished) < 6, "the kill must land mid-batch"
    subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, timeout=600)
    after = _lines(episodes)
    keys = [json.loads(line)["key"] for line in after]
    assert sorted(keys) == sorted(set(keys)) and len(keys) == 6
    assert after[: len(finished)] == finished, "finished episodes are kept byte for byte"


@pytest.mark.slow
def test_ray_backend_runs_the_same_episode_function(tmp_path):
    """In a process and a home of its own: Ray keeps its token and auth mode for the process, and this
    machine's home may hold another token (token and disabled modes are the cluster tests')."""
    pytest.importorskip("ray")
    code = (
        "import sys, pathlib; from tests.test_navsim_runner import _spec; from navsim.api import run_eval; "
        "s = run_eval(_spec(pathlib.Path(sys.argv[1]), backend='ray', workers=2)); "
        "assert s.episodes == 2 and s.errors == 0, s"
    )
    env = {**os.environ, "HOME": str(tmp_path / "home")}
    for name in ("RAY_AUTH_TOKEN", "RAY_AUTH_TOKEN_PATH", "RAY_ADDRESS", "RAY_AUTH_MODE"):
        env.pop(name, None)
    done = subprocess.run(
        [sys.executable, "-c", code, str(tmp_path / "run")],
        env=env, cwd=ROOT, capture_output=True, text=True, timeout=600,
    )  # fmt: skip
    assert done.returncode == 0, done.stderr[-3000:]


def test_a_worker_holds_one_navigator_at_a_time(monkeypatch):
    """Another variant's model left in the worker would count in the next episodes' measured memory."""
    loaded = []
    monkeypatch.setattr(run_task, "load_navigator", lambda spec, weights: loaded.append(weights) or weights)
    monkeypatch.setattr(run_task, "_worker_cache", {})
    task = run_task.EpisodeTask(
        key="k", variant="dense", episode_index=0, navigator="reference", dataset=None, loop=SHORT,
        frame_size_px=64, seed=0, rerun="off", recording_path=None, recording_id="r", weights_path=None,
    )  # fmt: skip
    glued = dataclasses.replace(task, variant="wanda-2:4", weights_path="variants/w24.safetensors")
    assert run_task._navigator(task) is None and run_task._navigator(task) is None  # cached, loaded once
    assert run_task._navigator(glued) == "variants/w24.safetensors"
    assert list(run_task._worker_cache) == [("navigator", "reference", "variants/w24.safetensors")]
    assert loaded == [None, "variants/w24.safetensors"]


def test_variants_compared_in_one_run_each_get_a_fresh_process_even_with_one_worker(tmp_path, monkeypatch):
    """Their peak memory is compared: none may count another's model, nor what this process holds."""
    monkeypatch.setattr(run_task, "_worker_cache", {})
    spec = _spec(tmp_path, navigator="py:tests.plugin_navigator:build", variants=("dense", "magnitude-2:4"))
    summary = run_eval(dataclasses.replace(spec, episodes=1))
    assert summary.errors == 0 and summary.ran == 2
    assert run_task._worker_cache == {}, "no episode ran in this process"
    run_eval(_spec(tmp_path / "single", episodes=1))
    assert list(run_task._worker_cache) == [("navigator", "forward", None)], "one variant runs here"


def test_a_model_navigator_after_a_rendered_run_in_the_same_process(tmp_path):
    """Episodes render through Mesa's llvmpipe on a CPU box, whose LLVM crashes Triton's when Triton is
    imported after it (torch imports Triton with its compiler): a run in this process loads it first."""
    code = (
        "from locomotion.gl import configure_gl\n"
        "configure_gl()\n"
        "from navsim.run.runner import run_eval\nfrom navsim.run.spec import eval_spec\n"
        "spec = eval_spec(navigator='forward', episodes=1, max_steps=20, rerun='off', "
        f"out={str(tmp_path)!r})\n"
        "run_eval(spec)\n"
        "import torch._dynamo\n"
        "print('alive')\n"
    )
    env = {k: v for k, v in os.environ.items() if k != "TRITON_INTERPRET"}
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, cwd=ROOT)
    assert out.returncode == 0 and out.stdout.strip() == "alive", out.stderr[-2000:]


def test_flags_and_an_http_body_become_the_same_spec_by_one_path(tmp_path):
    from navsim.service.config import ServiceConfig
    from navsim.service.spec import RunRequest, to_eval_spec

    a, b = (e.episode_id for e in load_episodes(DatasetSpec())[:2])  # the service checks that they exist
    flags = run_spec.eval_spec(
        navigator=" reference ", variants="dense, ,wanda-2:4", episode_ids=f"{a},{b}", max_steps=150, out="x"
    )
    assert flags.navigator == "reference" and flags.variants == ("dense", "wanda-2:4")
    assert flags.episode_ids == (a, b) and flags.loop == LoopConfig(max_steps=150)
    assert run_spec.eval_spec(navigator="forward", episode_ids=None).episode_ids == ()
    assert run_spec.eval_spec(navigator="forward").loop == LoopConfig()
    body = RunRequest(navigator="reference", variants=["dense", "wanda-2:4"], episode_ids=[a, b])
    served = to_eval_spec(body, ServiceConfig(runs_dir=tmp_path), tmp_path / "run")
    assert served.identity() == dataclasses.replace(flags, loop=LoopConfig()).identity()


def test_a_dense_run_prepares_its_episodes_without_importing_torch_or_trimesh(tmp_path):
    """The parent of a run whose variants are all dense checks its start and lays out its variants
    without the compression toolkit (torch, seconds to import) or the mesh library."""
    code = (
        "import sys\n"
        "from pathlib import Path\n"
        "from navsim.run.spec import EvalSpec\n"
        "from navsim.run.preflight import check_start\n"
        "from navsim.run.variants import prepare_variants\n"
        f"spec = EvalSpec(navigator='oracle', episodes=2, out={str(tmp_path / 'run')!r})\n"
        "check_start(spec)\n"
        "assert prepare_variants('oracle', ('dense',), Path(spec.out), 128) == {'dense': None}\n"
        "print(sorted(m for m in ('torch', 'trimesh', 'transformers') if m in sys.modules))\n"
    )
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(sys.path)}
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]"


def test_workers_start_with_the_episode_code_imported_by_a_fork_server_started_before_the_checks(tmp_path):
    """The fork server imports MuJoCo, the world and the dataset loaders once, beginning before the run's
    start checks; rerun, whose import starts threads, is left to the workers that record."""
    from navsim.run import backends
    from tests.worker_probe import Probe, imported

    backends.start_workers_early(_spec(tmp_path, workers=2))
    probe = Probe(("mujoco", "navsim.engine.world", "scenes.dataset", "rerun"))
    records = list(backends.run_pool([probe, probe], 2, lambda: False, imported))
    preloaded = {"mujoco": True, "navsim.engine.world": True, "scenes.dataset": True, "rerun": False}
    assert records == [preloaded] * 2


_FORK_SERVER_PROBE = """
import os, sys
from navsim.cli import options

from tests.processes import children_of

def fork_server_running():
    return bool(children_of(os.getpid(), b"forkserver"))

checked = options.eval_spec
def eval_spec(**kw):
    print("dataset read with a fork server running:", fork_server_running(), "scenes.dataset" in sys.modules)
    return checked(**kw)
options.eval_spec = eval_spec
try:
    options.checked_spec(navigator="oracle", workers=int(sys.argv[1]), out=sys.argv[2])
except options.InputError as exc:
    print("refused:", exc)
"""


@pytest.mark.parametrize(
    ("workers", "started"), [(2, True), (1, False), (0, False)], ids=["workers", "inline", "bad option"]
)
def test_a_command_starts_its_fork_server_before_the_dataset_is_read(tmp_path, workers, started):
    """So that the server's imports overlap the spec's check and the command's own imports; a run in the
    command's process, or options that make no spec, start none."""
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(sys.path)}
    out = subprocess.run(
        [sys.executable, "-c", _FORK_SERVER_PROBE, str(workers), str(tmp_path / "run")],
        env=env,
        capture_output=True,
        text=True,
        check=True,
    ).stdout
    assert f"dataset read with a fork server running: {started} False" in out
    assert ("refused: workers must be >= 1" in out) == (workers == 0)


def test_asking_for_more_episodes_than_the_split_has_says_so(caplog):
    from navsim.run.preflight import chosen_episodes

    dataset = DatasetSpec()
    available = len(load_episodes(dataset))
    assert len(chosen_episodes(dataset, available + 1, ())) == available
    assert f"has {available} loadable episodes: running all, not {available + 1}" in caplog.text


def _workers_of(pid: int) -> list[int]:
    """The run's worker processes: the children of the fork server that the runner `pid` started."""
    return [w for server in children_of(pid, b"forkserver") for w in children_of(server, b"forkserver")]


@pytest.mark.skipif(sys.platform != "linux", reason="the parent-death signal is Linux's")
def test_workers_end_with_a_runner_killed_outright(tmp_path):
    cmd = [sys.executable, "-m", "navsim", "eval", "--navigator", "forward", "--episodes", "40", "--workers",
           "2", "--max-steps", "400", "--rerun", "off", "--out", str(tmp_path / "run")]  # fmt: skip
    runner = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        deadline = time.monotonic() + 120
        while len(_workers_of(runner.pid)) < 2 and time.monotonic() < deadline:
            time.sleep(0.1)
        workers = _workers_of(runner.pid) + children_of(runner.pid, b"forkserver")
        assert len(workers) == 3, "the run started its fork server and two workers"
        runner.kill()  # SIGKILL: no cleanup code runs in the runner
        runner.wait()
        deadline = time.monotonic() + 30
        while any(alive(w) for w in workers) and time.monotonic() < deadline:
            time.sleep(0.1)
        assert not [w for w in workers if alive(w)], "workers outlived their runner"
    finally:
        runner.kill()
