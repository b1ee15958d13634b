"""Ray across nodes that share no disk: real two-node clusters on loopback (each node its own temporary
folder), in Ray's token authentication mode and with it disabled, each started from a home that holds no
Ray token; the tasks get the user dataset and the variants through the object store, never from the
driver's folders, and the episodes match the local backend's. A driver a cluster would not accept is
refused in one line before its run folder exists, and the token is never printed or written."""

import contextlib
import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator
from dataclasses import dataclass, replace
from pathlib import Path

import pytest

import navsim  # noqa: F401  (headless GL before mujoco loads)
from navsim.engine.episode import LoopConfig
from navsim.engine.metrics import TIMING_METRICS
from navsim.run import ray_files
from navsim.run.preflight import check_ray_address
from navsim.run.ray_auth import TOKEN_FIX, token_source
from navsim.run.results import EPISODES_FILE, RECORDINGS_DIR, read_episodes
from navsim.run.runner import run_eval
from navsim.run.sources import DatasetSpec
from navsim.run.spec import EvalSpec
from navsim.run.task import EpisodeTask
from navsim.run.variants import VARIANTS_DIR
from scenes.dataset import load_dataset
from scenes.errors import InputError
from scenes.vlnce import write_episodes
from tests.ports import LOOPBACK_HOST, free_port

REPO = Path(__file__).resolve().parents[1]


def _ray(*args: str, env: dict) -> None:
    ray = str(Path(sys.executable).with_name("ray"))
    done = subprocess.run(
        [ray, *args], env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, timeout=180
    )
    assert done.returncode == 0, f"ray {' '.join(args)} exited with {done.returncode}:\n{done.stderr[-3000:]}"


def _wait_for_nodes(count: int, address: str, env: dict, timeout_s: float = 90.0) -> None:
    """`ray status` lists a node a few seconds after it joined."""
    ray = str(Path(sys.executable).with_name("ray"))
    deadline, text = time.monotonic() + timeout_s, ""
    while time.monotonic() < deadline:
        status = subprocess.run(
            [ray, "status", f"--address={address}"], env=env, capture_output=True, text=True
        )
        text = status.stdout
        if text.count(" node_") >= count:
            return
        time.sleep(1.0)
    raise AssertionError(f"the cluster did not reach {count} nodes:\n{text}")


def _processes_naming(text: str) -> list[tuple[int, str]]:
    out = []
    for proc in Path("/proc").iterdir():
        try:
            cmdline = (proc / "cmdline").read_bytes().decode(errors="replace")
        except OSError:
            continue
        if proc.name.isdigit() and text in cmdline:
            out.append((int(proc.name), cmdline))
    return out


def _uses(proc: Path, folders: tuple[str, ...]) -> bool:
    """Names one of the folders on its command line or has a file open in one (Ray's agents rename
    themselves, which overwrites their command line and environment, but keep their logs open)."""
    try:
        cmdline = (proc / "cmdline").read_bytes().decode(errors="replace")
        if any(folder in cmdline for folder in folders):
            return True
        for fd in (proc / "fd").iterdir():
            with contextlib.suppress(OSError):
                if any(os.readlink(fd).startswith(folder) for folder in folders):
                    return True
    except OSError:
        return False
    return False


def _cluster_processes(*folders: str) -> list[int]:
    """Every process of the test's cluster: each uses its node's temporary folder."""
    me = os.getpid()
    return [
        int(p.name)
        for p in Path("/proc").iterdir()
        if p.name.isdigit() and int(p.name) != me and _uses(p, folders)
    ]


#: how long a cluster's processes get to end after SIGTERM before SIGKILL: its log monitors and agents end
#: at once, its GCS server and raylets not within 10 s, and none holds anything the tests read
TERM_GRACE_S = 2.0


def _stop_cluster(*folders: str) -> None:
    """Its processes, by id, terminated then killed: `ray stop` would stop every cluster on the machine."""
    for sig, grace_s in ((signal.SIGTERM, TERM_GRACE_S), (signal.SIGKILL, 10.0)):
        pids = _cluster_processes(*folders)
        for pid in pids:
            with contextlib.suppress(ProcessLookupError):
                os.kill(pid, sig)
        deadline = time.monotonic() + grace_s
        while time.monotonic() < deadline and any(Path(f"/proc/{p}").exists() for p in pids):
            time.sleep(0.2)


@dataclass(frozen=True)
class Cluster:
    address: str
    worker_tmp: Path
    #: how a driver joins it: a home of its own (in token mode holding the token Ray generated in it,
    #: ~/.ray/auth_token) and the cluster's RAY_AUTH_MODE
    env: dict

    @property
    def home(self) -> Path:
        return Path(self.env["HOME"])


def _ray_env(home: str, mode: str) -> dict:
    """This environment less any Ray token or mode it holds, with `home` as HOME."""
    env = {k: v for k, v in os.environ.items() if not k.startswith("RAY_AUTH_")}
    return {
        **env,
        "HOME": home,
        "RAY_AUTH_MODE": mode,
        "PYTHONPATH": str(REPO),
        "RAY_USAGE_STATS_ENABLED": "0",
    }


@contextlib.contextmanager
def _two_nodes(mode: str) -> Iterator[Cluster]:
    """A head and a worker node on loopback, in `mode` (token or disabled), started from a home that
    held no Ray token, as on a fresh machine, whatever ran before on this one."""
    port = free_port()
    home = tempfile.mkdtemp(prefix="rhome")
    head_tmp, worker_tmp = tempfile.mkdtemp(prefix="rh"), tempfile.mkdtemp(prefix="rw")  # short: socket paths
    env = _ray_env(home, mode)
    common = ("--node-ip-address=127.0.0.1", "--num-cpus=1", "--disable-usage-stats")
    try:
        if mode == "token":
            _ray("get-auth-token", "--generate", env=env)  # into HOME/.ray/auth_token; stdout discarded
        _ray(
            "start",
            "--head",
            f"--port={port}",
            f"--temp-dir={head_tmp}",
            "--include-dashboard=false",
            *common,
            env=env,
        )
        _ray("start", f"--address=127.0.0.1:{port}", f"--temp-dir={worker_tmp}", *common, env=env)
        _wait_for_nodes(2, f"127.0.0.1:{port}", env)
        yield Cluster(f"127.0.0.1:{port}", Path(worker_tmp), env)
    finally:
        _stop_cluster(head_tmp, worker_tmp)
        assert _cluster_processes(head_tmp, worker_tmp) == [], "no process of the test's cluster is left"
        for folder in (head_tmp, worker_tmp, home):
            shutil.rmtree(folder, ignore_errors=True)


@pytest.fixture(scope="module")
def token_cluster():
    """One cluster in Ray's default mode for the module's tests (starting one costs ~15 s); the test that
    kills its worker node comes last."""
    pytest.importorskip("ray")
    with _two_nodes("token") as cluster:
        yield cluster


@pytest.fixture(scope="module")
def disabled_cluster():
    pytest.importorskip("ray")
    with _two_nodes("disabled") as cluster:
        yield cluster


@pytest.fixture
def two_node_cluster(token_cluster, monkeypatch):
    """The token cluster, with this process as a driver that finds the token as Ray does by default."""
    for var in ("RAY_AUTH_MODE", "RAY_AUTH_TOKEN", "RAY_AUTH_TOKEN_PATH"):
        monkeypatch.delenv(var, raising=False)
    monkeypatch.setenv("HOME", str(token_cluster.home))
    return token_cluster


def _token(cluster: Cluster) -> str:
    return (cluster.home / ".ray" / "auth_token").read_text().strip()


def _holds(folder: Path, text: str) -> list[Path]:
    """The files under `folder` whose bytes contain `text`."""
    return [p for p in folder.rglob("*") if p.is_file() and text.encode() in p.read_bytes()]


def _episodes(folder: Path) -> dict:
    out = {}
    for r in read_episodes(folder / EPISODES_FILE).records:
        assert r["status"] == "ok", r.get("error")
        metrics = {k: v for k, v in r["result"]["metrics"].items() if k not in TIMING_METRICS}
        out[r["key"]] = (metrics, [a["text"] for a in r["result"]["actions"]])
    return out


def _worker_logs(node_tmp: Path, before: dict[Path, str]) -> dict[Path, str]:
    """The node's worker logs, each less what it held in `before` (the cluster ran earlier tests)."""
    logs = {p: p.read_text(errors="replace") for p in node_tmp.glob("session_*/logs/worker-*.out")}
    return {p: text[len(before.get(p, "")) :] for p, text in logs.items()}


@pytest.mark.slow
def test_a_cluster_sharing_no_disk_gets_dataset_and_variants_through_ray(
    tmp_path, monkeypatch, capfd, two_node_cluster
):
    user = tmp_path / "user"
    dataset_file = write_episodes(user / "mine.json.gz", load_dataset("builtin", "val_unseen").episodes[:1])
    kw = {
        "navigator": "reference",
        "variants": ("dense", "magnitude-2:4"),
        "dataset": DatasetSpec(str(dataset_file), "val_unseen"),
        "loop": LoopConfig(max_steps=25),
        "rerun": "save",
    }
    run_eval(EvalSpec(out=str(tmp_path / "local"), **kw))

    real_pack, hidden = ray_files.pack, tmp_path / "hidden"

    def pack_then_hide(tasks):
        """Once packed, the driver's dataset and variant files are gone: a task reading them would fail."""
        shipment = real_pack(tasks)
        hidden.mkdir()
        shutil.move(user, hidden / "user")
        shutil.move(tmp_path / "ray" / VARIANTS_DIR, hidden / VARIANTS_DIR)
        return shipment

    monkeypatch.setattr(ray_files, "pack", pack_then_hide)
    address, worker_node_tmp = two_node_cluster.address, two_node_cluster.worker_tmp
    summary = run_eval(
        EvalSpec(out=str(tmp_path / "ray"), backend="ray", ray_address=address, workers=2, **kw)
    )
    assert summary.errors == 0 and summary.ran == 2  # a task each: one node has one CPU
    assert any("evaluate_shipped" in text for text in _worker_logs(worker_node_tmp, {}).values()), (
        "the second node ran episodes too"
    )
    assert hidden.joinpath(VARIANTS_DIR).is_dir() and not user.exists()
    assert _episodes(tmp_path / "ray") == _episodes(tmp_path / "local")
    recordings = sorted(p.name for p in (tmp_path / "ray" / RECORDINGS_DIR).glob("*.rrd"))
    assert recordings == sorted(p.name for p in (tmp_path / "local" / RECORDINGS_DIR).glob("*.rrd"))
    assert len(recordings) == 2 and all(
        (tmp_path / "ray" / RECORDINGS_DIR / n).stat().st_size > 0 for n in recordings
    )
    token = _token(two_node_cluster)
    assert token not in "".join(capfd.readouterr()) and _holds(tmp_path / "ray", token) == []


def test_a_shipment_keeps_a_scene_folders_layout_and_tasks_read_their_copy(tmp_path, monkeypatch):
    (tmp_path / "node").mkdir()
    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path / "node"))  # the node's temporary folder
    scenes = tmp_path / "scenes"
    (scenes / "mp3d" / "a").mkdir(parents=True)
    (scenes / "mp3d" / "a" / "a.glb").write_bytes(b"glb")
    episodes = tmp_path / "val.json.gz"
    episodes.write_bytes(b"episodes")
    task = EpisodeTask(
        key="dense/1", variant="dense", episode_index=0, navigator="forward",
        dataset=DatasetSpec(str(episodes), "val", str(scenes)), loop=LoopConfig(), frame_size_px=32, seed=0,
        rerun="save", recording_path=str(tmp_path / "run" / "recordings" / "dense__1.rrd"), recording_id="r",
        video_path=str(tmp_path / "run" / "videos" / "dense__1.mp4"),
    )  # fmt: skip
    shipment = ray_files.pack([task])
    assert sorted(shipment.files) == ["dataset/val.json.gz", "scenes/mp3d/a/a.glb"]
    local = ray_files.localise(task, shipment, tmp_path / "node_recordings")
    assert Path(local.dataset.scenes_dir, "mp3d", "a", "a.glb").read_bytes() == b"glb"
    assert Path(local.dataset.name).read_bytes() == b"episodes"
    assert Path(local.dataset.name).is_relative_to(tmp_path / "node" / ray_files.NODE_DIR)
    assert local.recording_path == str(tmp_path / "node_recordings" / "dense__1.rrd")
    assert local.video_path == str(tmp_path / "node_recordings" / "dense__1.mp4")
    shipped = {"key": "dense/1", ray_files.RECORDING_KEY: b"rrd", ray_files.VIDEO_KEY: b"mp4"}
    record = ray_files.store_recording(shipped, task)
    assert record == {"key": "dense/1"} and Path(task.recording_path).read_bytes() == b"rrd"
    assert Path(task.video_path).read_bytes() == b"mp4"


def test_an_hf_checkpoint_travels_with_its_tasks_unless_it_is_too_large(tmp_path, monkeypatch):
    (tmp_path / "node").mkdir()
    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path / "node"))
    checkpoint = tmp_path / "models" / "tiny-vla"
    checkpoint.mkdir(parents=True)
    (checkpoint / "config.json").write_text("{}")
    (checkpoint / "model.safetensors").write_bytes(b"w" * 1000)
    task = EpisodeTask(
        key="dense/1", variant="dense", episode_index=0, navigator=f"hf:{checkpoint}", dataset=DatasetSpec(),
        loop=LoopConfig(), frame_size_px=32, seed=0, rerun="off", recording_path=None, recording_id="r",
    )  # fmt: skip
    shipment = ray_files.pack([task, replace(task, key="dense/2")])
    assert sorted(shipment.files) == [
        "navigator/tiny-vla/config.json",
        "navigator/tiny-vla/model.safetensors",
    ]
    local = ray_files.localise(task, shipment, tmp_path / "node_recordings")
    node_checkpoint = Path(local.navigator.removeprefix("hf:"))
    assert node_checkpoint.is_relative_to(tmp_path / "node" / ray_files.NODE_DIR)
    assert (node_checkpoint / "model.safetensors").read_bytes() == b"w" * 1000
    with_options = replace(task, navigator=f"hf:{checkpoint}?max_new_tokens=8&dtype=bfloat16")
    assert sorted(ray_files.pack([with_options]).files) == sorted(shipment.files)
    moved = ray_files.localise(with_options, shipment, tmp_path / "node_recordings").navigator
    assert moved == f"hf:{node_checkpoint}?max_new_tokens=8&dtype=bfloat16", "the spec's options go with it"
    monkeypatch.setattr(ray_files, "SHIP_LIMIT_BYTES", 500)  # larger: the nodes must have it (a shared disk)
    big = ray_files.pack([task])
    assert big.files == {} and ray_files.localise(task, big, tmp_path / "r").navigator == task.navigator


def _navsim(*args: str, env: dict) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "navsim", *args], env=env, capture_output=True, text=True, timeout=300
    )


def _eval_on(address: str, out: Path) -> tuple[str, ...]:
    return (
        "eval", "--navigator", "forward", "--episodes", "2", "--max-steps", "25", "--rerun", "off",
        "--backend", "ray", "--address", address, "--workers", "2", "--out", str(out),
    )  # fmt: skip


@pytest.mark.slow
@pytest.mark.parametrize("mode", ["token", "disabled"])
def test_navsim_eval_runs_on_a_cluster_in_either_auth_mode(mode, request, tmp_path):
    cluster = request.getfixturevalue(f"{mode}_cluster")
    done = _navsim(*_eval_on(cluster.address, tmp_path / "run"), env=cluster.env)
    assert done.returncode == 0, done.stderr[-3000:]
    records = read_episodes(tmp_path / "run" / EPISODES_FILE).records
    assert len(records) == 2 and all(r["status"] == "ok" for r in records)
    if mode == "token":
        token = _token(cluster)
        assert token not in done.stdout + done.stderr and _holds(tmp_path / "run", token) == []


WRONG_TOKEN = "not-the-heads-token"


@pytest.mark.slow
@pytest.mark.parametrize(
    ("mode", "command", "driver_env", "says"),
    [
        ("token", "study", {"HOME": "{empty}"}, "token authentication is on (RAY_AUTH_MODE=token"),
        (
            "token",
            "eval",
            {"RAY_AUTH_TOKEN": WRONG_TOKEN},
            "refused this machine's token (from RAY_AUTH_TOKEN)",
        ),
        ("token", "eval", {"RAY_AUTH_MODE": "disabled"}, "wants a token, and RAY_AUTH_MODE=disabled here"),
        ("disabled", "eval", {"RAY_AUTH_MODE": "token", "RAY_AUTH_TOKEN": WRONG_TOKEN}, "refused this"),
    ],
)
def test_a_driver_the_cluster_would_not_accept_is_one_line_before_the_run_folder(
    mode, command, driver_env, says, request, tmp_path
):
    cluster = request.getfixturevalue(f"{mode}_cluster")
    (tmp_path / "empty").mkdir()
    env = {**cluster.env, **{k: v.format(empty=tmp_path / "empty") for k, v in driver_env.items()}}
    out = tmp_path / "run"
    if command == "eval":
        args = _eval_on(cluster.address, out)
    else:
        args = ("study", "--short", "--backend", "ray", "--address", cluster.address, "--out", str(out))
    done = _navsim(*args, env=env)
    lines = done.stderr.strip().splitlines()
    assert done.returncode == 2 and len(lines) == 1, done.stderr
    assert lines[0].startswith("navsim: error:") and says in lines[0] and "ray get-auth-token" in lines[0]
    secrets = [WRONG_TOKEN, *([_token(cluster)] if mode == "token" else [])]
    assert not [s for s in secrets if s in done.stderr + done.stdout]
    assert not out.exists() and not (tmp_path / "empty" / ".ray").exists()


def test_no_token_in_token_mode_is_refused_before_ray_connects(tmp_path, monkeypatch):
    pytest.importorskip("ray")
    for var in ("RAY_AUTH_MODE", "RAY_AUTH_TOKEN", "RAY_AUTH_TOKEN_PATH"):
        monkeypatch.delenv(var, raising=False)
    monkeypatch.setenv("HOME", str(tmp_path))
    with socket.create_server((LOOPBACK_HOST, 0)) as head:  # something answers at the address
        address = f"{LOOPBACK_HOST}:{head.getsockname()[1]}"
        with pytest.raises(InputError, match="this machine has no token") as refused:
            check_ray_address(address)
    assert address in refused.value.message and TOKEN_FIX in refused.value.message
    assert not (tmp_path / ".ray").exists(), "no token is made for a cluster that has its own"


@pytest.mark.parametrize(
    ("environ", "source"),
    [
        ({"RAY_AUTH_TOKEN": "t", "RAY_AUTH_TOKEN_PATH": "/p"}, "RAY_AUTH_TOKEN"),
        ({"RAY_AUTH_TOKEN_PATH": "/p"}, "RAY_AUTH_TOKEN_PATH=/p"),
        ({}, "~/.ray/auth_token"),
    ],
)
def test_the_token_is_named_by_where_ray_reads_it(environ, source):
    assert token_source(environ) == source


def _raylet_of(node_tmp: Path) -> int:
    pids = [pid for pid, cmdline in _processes_naming(str(node_tmp)) if "raylet" in cmdline.split("\0")[0]]
    assert pids, f"no raylet runs with {node_tmp}"
    return pids[0]


@pytest.mark.slow
def test_a_worker_node_lost_mid_run_loses_and_repeats_no_episode(tmp_path, two_node_cluster):
    address, worker_node_tmp = two_node_cluster.address, two_node_cluster.worker_tmp
    raylet = _raylet_of(worker_node_tmp)
    logs_before = _worker_logs(worker_node_tmp, {})
    killed = []

    def kill_the_worker_node(progress):
        if not killed:
            os.kill(raylet, signal.SIGKILL)  # the node's tasks die with it
            killed.append(progress.done)

    spec = EvalSpec(
        navigator="forward", episodes=6, rerun="off", loop=LoopConfig(max_steps=300),
        out=str(tmp_path / "ray"), backend="ray", ray_address=address, workers=2,
    )  # fmt: skip
    summary = run_eval(spec, progress=kill_the_worker_node)
    keys = [r["key"] for r in read_episodes(tmp_path / "ray" / EPISODES_FILE).records]
    assert killed == [1] and summary.errors == 0
    assert any("evaluate_shipped" in text for text in _worker_logs(worker_node_tmp, logs_before).values()), (
        "the lost node had taken episodes"
    )
    assert sorted(keys) == sorted(set(keys)) and len(keys) == 6
