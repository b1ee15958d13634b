"""`navsim view --web`: rerun's web viewer and a run's recordings on one loopback port, served by the real
command in a child process; no display -> an error pointing to --web; a taken port -> one line."""

import json
import os
import re
import signal
import socket
import subprocess
import sys
import threading
import time
import urllib.error
import urllib.request
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
import rerun as rr

from navsim.cli import main
from navsim.run.results import RECORDINGS_DIR, RUN_FILE
from navsim.support import rerun_process
from navsim.view import viewer
from tests.ports import free_port

ROOT = Path(__file__).resolve().parents[1]
START_TIMEOUT_S = 30


def _run_folder(tmp_path: Path) -> Path:
    """A run as `navsim view` reads it: run.json and one recording (a few points, no simulation)."""
    run = tmp_path / "run"
    (run / RECORDINGS_DIR).mkdir(parents=True)
    (run / RUN_FILE).write_text(json.dumps({"config": {"variants": ["dense"]}}))
    rec = rr.RecordingStream("navsim-test", recording_id="dense__ep1")
    rec.save(run / RECORDINGS_DIR / "dense__ep1.rrd")
    rec.log("world/points", rr.Points3D(np.zeros((3, 3))), static=True)
    rec.flush()
    rec.disconnect()
    return run


def _get(url: str, method: str = "GET") -> tuple[int, bytes]:
    deadline = time.monotonic() + START_TIMEOUT_S
    while True:
        try:
            request = urllib.request.Request(url, method=method)
            with urllib.request.urlopen(request, timeout=START_TIMEOUT_S) as r:
                return r.status, r.read()
        except urllib.error.HTTPError as exc:
            return exc.code, exc.read()
        except urllib.error.URLError:  # not listening yet
            if time.monotonic() > deadline:
                raise
            time.sleep(0.2)


def _web_view(run: Path, port: int, tmp: Path) -> subprocess.Popen:
    """`navsim view RUN --web` as a user starts it, in a child process, its temporary folders in `tmp`."""
    pythonpath = os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")])
    env = {**os.environ, "PYTHONPATH": pythonpath, "TMPDIR": str(tmp)}
    cmd = [sys.executable, "-m", "navsim", "view", str(run), "--web", "--port", str(port)]
    return subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def _rerun_pids(port: int) -> list[int]:
    """rerun's web-viewer processes (the wrapper and its binary) serving the recordings of this port."""
    lines = subprocess.run(["ps", "-ewwo", "pid=,args="], capture_output=True, text=True).stdout.splitlines()
    return [int(line.split()[0]) for line in lines if f"127.0.0.1:{port}/recordings" in line]


def _without_rerun(port: int, timeout_s: float = 10) -> bool:
    """Whether they are gone within the timeout (the binary may end a moment after the wrapper)."""
    deadline = time.monotonic() + timeout_s
    while _rerun_pids(port) and time.monotonic() < deadline:
        time.sleep(0.1)
    return not _rerun_pids(port)


def _stop(proc: subprocess.Popen, port: int) -> None:
    """End the command and whatever rerun process a failed test left."""
    proc.kill()
    proc.wait()
    for pid in _rerun_pids(port):
        os.kill(pid, signal.SIGKILL)


def test_web_view_serves_the_viewer_and_the_recordings_on_loopback_until_ctrl_c(tmp_path):
    run = _run_folder(tmp_path)
    port = free_port()
    proc = _web_view(run, port, tmp_path)
    try:
        base = f"http://127.0.0.1:{port}"
        status, page = _get(base + "/")
        assert status == 200 and b"<title>Rerun Viewer</title>" in page
        assert b'src="re_viewer.js"' in page and b"re_viewer_bg.wasm" in page
        status, script = _get(base + "/re_viewer.js")
        assert status == 200 and len(script) > 10_000
        status, wasm = _get(base + "/re_viewer_bg.wasm")
        assert status == 200 and wasm[:4] == b"\0asm"
        status, body = _get(base + "/recordings/dense__ep1.rrd")
        assert status == 200 and body == (run / RECORDINGS_DIR / "dense__ep1.rrd").read_bytes()
        assert _get(base + "/recordings/../run.json")[0] == 404
        assert _get(base + "/recordings/nope.rrd")[0] == 404
        assert b"dense__ep1.rrd" in _get(base + "/recordings/")[1]
        assert _get(base + "/no-such-asset.js")[0] == 404  # rerun's own answer, passed on
        assert _get(base + "/recordings/dense__ep1.rrd", method="POST")[0] == 405
        listening = subprocess.run(["ss", "-ltnH"], capture_output=True, text=True).stdout
        assert f"0.0.0.0:{port}" not in listening and f"127.0.0.1:{port}" in listening
        proc.send_signal(signal.SIGINT)
        out, err = proc.communicate(timeout=15)
    finally:
        proc.kill()
        proc.wait()
    assert proc.returncode == 0, err
    url = re.search(r"open (\S+)", out).group(1)
    assert url == f"{base}/?url=http%3A%2F%2F127.0.0.1%3A{port}%2Frecordings%2Fdense__ep1.rrd"
    assert f"ssh -L {port}:127.0.0.1:{port}" in out
    with pytest.raises(ConnectionRefusedError):  # nothing listens any more, rerun's viewer server neither
        socket.create_connection(("127.0.0.1", port), timeout=5)
    assert _without_rerun(port)


def test_a_closed_terminal_stops_the_web_view_its_rerun_child_and_temporary_folder(tmp_path):
    """SIGHUP, what an SSH disconnect sends, ends it as Ctrl-C does."""
    run, port, tmp = _run_folder(tmp_path), free_port(), tmp_path / "tmp"
    tmp.mkdir()
    proc = _web_view(run, port, tmp)
    try:
        assert _get(f"http://127.0.0.1:{port}/")[0] == 200 and _rerun_pids(port)
        proc.send_signal(signal.SIGHUP)
        _, err = proc.communicate(timeout=15)
        assert proc.returncode == 0, err
        assert _without_rerun(port) and list(tmp.iterdir()) == []
    finally:
        _stop(proc, port)
    with pytest.raises(ConnectionRefusedError):
        socket.create_connection(("127.0.0.1", port), timeout=5)


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="the parent-death signal is Linux's")
def test_a_killed_web_view_takes_its_rerun_child_with_it(tmp_path):
    """SIGKILL runs no cleanup: the kernel ends the child (the `rerun` wrapper, which ends its binary)."""
    run, port = _run_folder(tmp_path), free_port()
    proc = _web_view(run, port, tmp_path)
    try:
        assert _get(f"http://127.0.0.1:{port}/")[0] == 200 and len(_rerun_pids(port)) == 2
        proc.kill()
        proc.wait()
        assert _without_rerun(port)
    finally:
        _stop(proc, port)


@pytest.fixture
def no_display(monkeypatch):
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    monkeypatch.setattr(sys, "platform", "linux")


def test_without_a_display_view_says_so_and_points_to_web(tmp_path, capsys, no_display):
    run = _run_folder(tmp_path)
    assert main(["view", str(run)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "no display" in err and "--web" in err
    assert main(["scenes", "view", "apt_1000000"]) == 2
    assert "--web" in capsys.readouterr().err


def test_native_viewer_binds_to_loopback_unless_asked(tmp_path, monkeypatch):
    run = _run_folder(tmp_path)
    monkeypatch.setenv("DISPLAY", ":0")
    calls = []

    def call(argv):
        calls.append((argv, [Path(a).is_file() for a in argv[3:]]))  # the scene's file exists while shown
        return 0

    monkeypatch.setattr(viewer, "subprocess", SimpleNamespace(call=call))
    assert main(["view", str(run)]) == 0
    assert main(["view", str(run), "--host", "0.0.0.0"]) == 0
    assert main(["scenes", "view", "apt_1000000"]) == 0
    binds = [argv[1:3] for argv, _ in calls]
    assert binds == [["--bind", "127.0.0.1"], ["--bind", "0.0.0.0"], ["--bind", "127.0.0.1"]]
    assert calls[2][0][3].endswith(".rrd") and calls[2][1] == [True]


def test_ctrl_c_in_the_native_viewer_exits_130_without_a_traceback(tmp_path, monkeypatch, capsys):
    run = _run_folder(tmp_path)
    monkeypatch.setenv("DISPLAY", ":0")

    def interrupted(argv):
        raise KeyboardInterrupt

    monkeypatch.setattr(viewer, "subprocess", SimpleNamespace(call=interrupted))
    assert main(["view", str(run)]) == 130
    assert "Traceback" not in capsys.readouterr().err


def test_eval_with_a_spawned_viewer_needs_a_display(tmp_path, capsys, no_display):
    argv = ["eval", "--navigator", "oracle", "--episodes", "1", "--out", str(tmp_path / "run")]
    assert main([*argv, "--rerun", "spawn"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "no display" in err and "navsim view RUN --web" in err
    assert not (tmp_path / "run").exists()


def test_a_spawned_viewer_listens_on_loopback_and_is_shared(monkeypatch):
    """`--rerun spawn`'s viewer: its gRPC server on 127.0.0.1 (rerun's SDK binds every interface), started
    once for all workers. With no display here the native window cannot open, so its command runs with
    --serve-grpc: rerun's gRPC server alone, bound as the viewer's would be."""
    port, started, logs = free_port(), [], []
    live = rerun_process._live_command(port)
    assert live[1:5] == ["--bind", "127.0.0.1", "--port", str(port)]
    monkeypatch.setattr(rerun_process, "_live_command", lambda port: [live[0], "--serve-grpc", *live[1:]])
    start = rerun_process.start

    def counted(cmd, log):
        logs.append(log)
        started.append(start(cmd, log))
        return started[-1]

    monkeypatch.setattr(rerun_process, "start", counted)
    try:
        url = rerun_process.spawn_live(port)
        assert rerun_process.spawn_live(port) == url == f"rerun+http://127.0.0.1:{port}/proxy"
        assert len(started) == 1
        listening = subprocess.run(["ss", "-ltnH"], capture_output=True, text=True).stdout
        assert f"127.0.0.1:{port}" in listening and f"0.0.0.0:{port}" not in listening
        rec = rr.RecordingStream("navsim-test", recording_id="spawned")
        rec.connect_grpc(url)
        rec.log("world/points", rr.Points3D(np.zeros((3, 3))), static=True)
        rec.flush()
        rec.disconnect()
    finally:
        for proc in started:
            rerun_process.stop(proc)
        for log in logs:
            log.unlink(missing_ok=True)


def test_a_taken_port_is_one_line(tmp_path, capsys):
    run = _run_folder(tmp_path)
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        line = f"navsim: error: port {port} on 127.0.0.1 is in use: pick another with --port\n"
        assert main(["view", str(run), "--web", "--port", str(port)]) == 2
        assert capsys.readouterr().err == line
        assert main(["scenes", "view", "apt_1000000", "--web", "--port", str(port)]) == 2  # before the scene
        assert capsys.readouterr() == ("", line)


def _raw(port: int, request: bytes) -> bytes:
    with socket.create_connection(("127.0.0.1", port), timeout=10) as s:
        s.sendall(request)
        answer = b""
        while chunk := s.recv(65536):
            answer += chunk
        return answer


def test_odd_requests_get_a_4xx_and_a_stalled_client_is_dropped(tmp_path, monkeypatch):
    """Names outside Latin-1, control characters, raw non-ASCII bytes and long names are answered, never
    dropped with a traceback; a client that stops mid-request is closed after the request timeout."""
    from navsim.view import webview

    monkeypatch.setattr(webview, "REQUEST_TIMEOUT_S", 0.5)
    recordings = webview.Recordings.of([tmp_path / "a.rrd"], tmp_path)
    server = webview.bind("127.0.0.1", 0)
    port = server.server_address[1]
    server.RequestHandlerClass = webview._handler(
        recordings, f"http://127.0.0.1:{port}", "http://127.0.0.1:9"
    )
    thread = threading.Thread(target=server.serve_forever, daemon=True)
    thread.start()
    try:
        for target, status in [
            (b"/recordings/%E2%82%AC", b"404"),
            (b"/recordings/%ff%fe", b"404"),
            (b"/recordings/" + b"x" * 60_000, b"404"),
            (b"/a\x01b", b"400"),
            (b"/a\x7fb", b"400"),
            (b"/\xe9", b"400"),
            (b"/asset.js", b"502"),  # the upstream viewer is not there
        ]:
            answer = _raw(port, b"GET " + target + b" HTTP/1.1\r\nHost: x\r\nConnection: close\r\n\r\n")
            assert answer.startswith(b"HTTP/1.0 " + status), (target[:40], answer[:80])
            assert len(answer) < 2_000, "a long name is not echoed whole"
        start = time.monotonic()
        assert _raw(port, b"GET /recordings/a.r") == b""  # closed unanswered
        assert time.monotonic() - start < 5
    finally:
        server.shutdown()
        server.server_close()
