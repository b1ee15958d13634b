"""One navigator process per variant: real servers on loopback, the same episodes as in-process, and no
server process outliving its run (finished, failed, or killed)."""

import os
import signal
import subprocess
import sys
import textwrap
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np
import pytest
import torch

import navsim  # noqa: F401  (headless GL before mujoco loads)
from navsim.cli import build_parser, main
from navsim.engine.episode import LoopConfig
from navsim.engine.metrics import TIMING_METRICS
from navsim.run import navigator_server as served
from navsim.run.devices import FAKE_GPUS_ENV
from navsim.run.results import EPISODES_FILE, read_episodes
from navsim.run.runner import run_eval
from navsim.run.spec import EvalSpec
from navsim.run.variants import VARIANTS_DIR, load_navigator, model_of, prepare_variants
from vla_bridge.llava_builder import TINY_SIZE, build_llava
from vla_bridge.observation import Observation

SHORT = LoopConfig(max_steps=50)
REPO = Path(__file__).resolve().parents[1]


def _spec(out, **kw):
    return EvalSpec(
        **{"navigator": "forward", "episodes": 2, "rerun": "off", "loop": SHORT, "out": str(out), **kw}
    )


def _servers_mentioning(text: str) -> list[int]:
    """Live navigator server processes whose command line names `text` (their run's folder)."""
    pids = []
    for proc in Path("/proc").iterdir():
        try:
            cmdline = (proc / "cmdline").read_bytes().decode(errors="replace")
        except OSError:
            continue
        if "navsim.run.navigator_server" in cmdline and text in cmdline:
            pids.append(int(proc.name))
    return pids


def _episodes(folder: Path) -> dict:
    """key -> what the navigator did and what it achieved (timings and memory apart)."""
    out = {}
    for r in read_episodes(folder / EPISODES_FILE).records:
        assert r["status"] == "ok", r.get("error")
        metrics = {k: v for k, v in r["result"]["metrics"].items() if k not in TIMING_METRICS}
        out[r["key"]] = (metrics, [a["text"] for a in r["result"]["actions"]], r["result"]["trajectory"])
    return out


@pytest.mark.slow
def test_a_served_model_gives_the_same_episodes_as_in_process(tmp_path):
    """The reference VLA reads its frames (PNG on the wire, lossless) and moves the robot: two queries
    an episode in 2 s, for the dense model and a variant the server builds."""
    kw = {"navigator": "reference", "variants": ("dense", "magnitude-2:4"), "episodes": 1}
    kw["loop"] = LoopConfig(max_steps=100)
    run_eval(_spec(tmp_path / "local", **kw))
    summary = run_eval(_spec(tmp_path / "served", navigator_server="cpu", **kw))
    assert summary.errors == 0 and summary.ran == 2
    local = _episodes(tmp_path / "local")
    assert sum(len(texts) for _, texts, _ in local.values()) >= 4
    assert _episodes(tmp_path / "served") == local
    assert [p.name for p in (tmp_path / "served" / VARIANTS_DIR).glob("*.safetensors")] == [
        "magnitude-2_4.safetensors"
    ], "the server built the variant into the run folder's cache"
    assert sorted(p.name for p in (tmp_path / "served" / served.LOGS_DIR).iterdir()) == [
        "dense.log",
        "magnitude-2_4.log",
    ]
    assert _servers_mentioning(str(tmp_path)) == []


def _visible_devices(pid: int) -> str | None:
    """CUDA_VISIBLE_DEVICES of a live process, None if it has none or has ended."""
    try:
        environ = Path(f"/proc/{pid}/environ").read_bytes().split(b"\0")
    except OSError:
        return None
    values = [e.split(b"=", 1)[1].decode() for e in environ if e.startswith(b"CUDA_VISIBLE_DEVICES=")]
    return values[0] if values else None


@pytest.mark.slow
def test_two_variants_on_two_gpus_are_served_at_once_one_per_gpu(tmp_path, monkeypatch):
    """Two fake GPUs (their servers compute on the CPU): the run starts both variants' servers together,
    each seeing only its GPU, and every episode of both runs through them."""
    monkeypatch.setenv(FAKE_GPUS_ENV, f"{8 * 2**30},{8 * 2**30}")
    monkeypatch.delenv("CUDA_VISIBLE_DEVICES", raising=False)
    seen: list[dict[int, str | None]] = []

    def look(_progress):
        seen.append({pid: _visible_devices(pid) for pid in _servers_mentioning(str(tmp_path))})

    kw = {"navigator": "reference", "variants": ("dense", "magnitude-2:4"), "workers": 2, "episodes": 1}
    summary = run_eval(_spec(tmp_path / "run", navigator_server="cuda", **kw), progress=look)
    assert summary.errors == 0 and summary.ran == 2
    assert len(seen) == 2 and all(sorted(up.values()) == ["0", "1"] for up in seen), seen
    assert len({pid for up in seen for pid in up}) == 2, "the same two servers throughout"
    records = read_episodes(tmp_path / "run" / EPISODES_FILE).records
    assert {r["variant"] for r in records} == set(kw["variants"])
    assert _servers_mentioning(str(tmp_path)) == []


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs CUDA")
def test_on_a_gpu_a_glued_variant_is_built_with_packed_2_4_weights_and_served(tmp_path):
    """What a GPU box's study runs: the server builds the variant on the GPU (bfloat16), its 2:4 layers
    packed for a sparse kernel, and the episodes run through it."""
    from vla_bridge.compress.modules import CompressedLinear

    variant = "wanda-2:4+gluestick-48"
    frame_size_px = EvalSpec(navigator="reference").frame_size_px
    weights = prepare_variants("reference", (variant,), tmp_path / "cache", frame_size_px, device="cuda")
    navigator = load_navigator("reference", weights[variant], device="cuda")
    try:
        layers = [m for m in model_of(navigator, "reference")[0].modules() if isinstance(m, CompressedLinear)]
        assert layers and any(m.a is not None for m in layers), "glued"
        assert any(m.packed is not None or m.values is not None for m in layers), "2:4 kernel form"
    finally:
        navigator.close()
    kw = {"navigator": "reference", "variants": (variant,), "episodes": 1, "loop": LoopConfig(max_steps=50)}
    summary = run_eval(_spec(tmp_path / "served", navigator_server="cuda", **kw))
    assert summary.errors == 0 and summary.ran == 1
    assert _servers_mentioning(str(tmp_path)) == []


def test_the_server_batches_concurrent_queries_and_stops_with_its_block(tmp_path):
    config = served.ServerConfig("forward", "dense", str(tmp_path / "variants"), 32, "auto", max_batch=8)
    frames = tuple(np.zeros((32, 32, 3), np.uint8) for _ in range(3))
    with served.NavigatorServer(config, tmp_path / "dense.log") as server:
        navigator = served.served_navigator(server.url)
        observations = [Observation(frames, f"walk to door {i}", 1.0) for i in range(6)]
        with ThreadPoolExecutor(6) as pool:
            actions = list(pool.map(navigator.act, observations))
        navigator.close()
        health = server.health()
        pid = server.pid
    assert {a.to_text() for a in actions} == {"The next action is move forward 25 cm"}
    assert health["queries"] == 6 and health["batches"] < 6, health
    assert not Path(f"/proc/{pid}").exists(), "stopped and reaped when the block ended"


def test_a_failed_run_stops_its_server(tmp_path):
    def fail(_progress):
        raise RuntimeError("the caller's progress callback failed")

    with pytest.raises(RuntimeError, match="progress callback"):
        run_eval(_spec(tmp_path, episodes=1, navigator_server="auto"), progress=fail)
    assert _servers_mentioning(str(tmp_path)) == []


def test_the_server_exits_when_its_runner_is_killed(tmp_path):
    script = textwrap.dedent(f"""
        import sys, time
        from pathlib import Path
        from navsim.run import navigator_server as served
        config = served.ServerConfig("forward", "dense", {str(tmp_path)!r}, 32, "cpu", 2)
        server = served.NavigatorServer(config, Path({str(tmp_path / "dense.log")!r})).__enter__()
        print(server.pid, flush=True)
        time.sleep(600)
    """)
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    runner = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE, text=True, env=env)
    try:
        pid = int(runner.stdout.readline())
        assert _servers_mentioning(str(tmp_path)) == [pid]  # the scan sees the server it must see gone
        os.kill(runner.pid, signal.SIGKILL)  # no cleanup code runs in the runner
        runner.wait()
        deadline = time.monotonic() + 30
        while _servers_mentioning(str(tmp_path)) and time.monotonic() < deadline:
            time.sleep(0.1)
        assert _servers_mentioning(str(tmp_path)) == [], f"server {pid} outlived its runner"
    finally:
        runner.kill()


def _not_a_checkpoint(folder: Path) -> Path:
    """Passes the start check (config, processor, model class: all but the weights) and fails in the
    server, which loads them."""
    build_llava(folder, TINY_SIZE)
    for weights in folder.glob("*.safetensors*"):
        weights.unlink()
    return folder


def test_a_server_that_cannot_build_its_navigator_fails_the_run_naming_its_log(tmp_path):
    broken = _not_a_checkpoint(tmp_path / "not_a_checkpoint")
    fails = r"(?s)variant 'dense' exited.*dense\.log.*no file named model\.safetensors"
    with pytest.raises(served.NavigatorServerError, match=fails):
        run_eval(_spec(tmp_path / "run", navigator=f"hf:{broken}", navigator_server="cpu"))


def test_the_command_prints_a_failed_server_as_its_log_tail_without_its_own_traceback(tmp_path, capsys):
    broken = _not_a_checkpoint(tmp_path / "not_a_checkpoint")
    args = ["eval", "--navigator", f"hf:{broken}", "--navigator-server", "cpu", "--episodes", "1"]
    assert main([*args, "--rerun", "off", "--out", str(tmp_path / "run")]) == 1
    err = capsys.readouterr().err
    assert err.startswith("navsim: error: navigator server for variant 'dense' exited"), err
    assert "no file named model.safetensors" in err and "navsim/run/" not in err


@pytest.mark.parametrize(
    ("kw", "message"),
    [
        ({"navigator": "oracle"}, "reads privileged state"),
        ({"backend": "ray"}, "needs backend local"),
        ({"navigator": "http://127.0.0.1:9"}, "already a server"),
        ({"navigator_server": "gpu"}, "must be one of off, auto, cpu, cuda"),
    ],
)
def test_server_modes_that_cannot_work_are_refused_before_the_run(tmp_path, kw, message):
    with pytest.raises(ValueError, match=message):
        _spec(tmp_path, **{"navigator_server": "auto", **kw})


def test_the_server_mode_is_not_part_of_the_experiment(tmp_path):
    assert _spec(tmp_path, navigator_server="auto").identity() == _spec(tmp_path).identity()


def test_eval_and_study_take_the_option(monkeypatch):
    args = build_parser().parse_args(
        ["eval", "--navigator", "reference", "--out", "x", "--navigator-server", "auto"]
    )
    assert args.navigator_server == "auto"
    seen = []
    monkeypatch.setattr("navsim.cli.study.run_and_summarise", lambda spec: seen.append(spec) or 0)
    assert main(["study", "--short", "--rerun", "off", "--navigator-server", "cuda", "--gpus", "0,1"]) == 0
    assert seen[0].navigator_server == "cuda" and seen[0].gpus == (0, 1)


def test_ctrl_c_twice_while_a_server_builds_its_variant_leaves_no_server(tmp_path):
    cmd = [sys.executable, "-m", "navsim", "eval", "--navigator", "reference", "--variants", "wanda-2:4",
           "--episodes", "2", "--rerun", "off", "--navigator-server", "cpu",
           "--out", str(tmp_path / "run")]  # fmt: skip
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    proc = subprocess.Popen(cmd, start_new_session=True, env=env, stderr=subprocess.PIPE)
    try:
        deadline = time.monotonic() + 120
        while not _servers_mentioning(str(tmp_path)) and time.monotonic() < deadline:
            time.sleep(0.1)
        assert _servers_mentioning(str(tmp_path)), "the run started its navigator server"
        for _ in range(2):  # the second comes while the first is stopping the server
            time.sleep(0.5)
            os.killpg(proc.pid, signal.SIGINT)
        _, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    assert proc.returncode == 130 and b"Traceback" not in err, err.decode()[-2000:]
    assert _servers_mentioning(str(tmp_path)) == []


def test_ctrl_c_stops_the_run_and_its_server(tmp_path):
    out = tmp_path / "run"
    # forward's episodes end at their first collision, 6 in about 4 s: 40 cannot finish before the Ctrl-C
    cmd = [sys.executable, "-m", "navsim", "eval", "--navigator", "forward", "--episodes", "40",
           "--workers", "2", "--max-steps", "400", "--rerun", "off", "--navigator-server", "auto",
           "--out", str(out)]  # fmt: skip
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    proc = subprocess.Popen(
        cmd, start_new_session=True, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE
    )
    try:
        deadline = time.monotonic() + 120
        while not _servers_mentioning(str(tmp_path)) and time.monotonic() < deadline:
            time.sleep(0.1)
        assert _servers_mentioning(str(tmp_path)), "the run started its navigator server"
        time.sleep(1.0)
        os.killpg(proc.pid, signal.SIGINT)  # what Ctrl-C sends: the whole foreground group
        _, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    assert proc.returncode == 130
    last = err.decode().rstrip().splitlines()[-1]
    assert last == "navsim: interrupted; the same command resumes the run from its recorded episodes"
    assert b"Traceback" not in err
    deadline = time.monotonic() + 15
    while _servers_mentioning(str(tmp_path)) and time.monotonic() < deadline:
        time.sleep(0.1)
    assert _servers_mentioning(str(tmp_path)) == []
