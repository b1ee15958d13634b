"""A user's mistakes on the `navsim` command line: one `navsim: error:` line, exit status 2, before any
work starts (no episode runs in these tests)."""

import json
import socket

import pytest
import torch

from navsim.cli import main
from scenes.dataset import BUILTIN_SPLITS
from tests.ports import LOOPBACK_HOST, free_port


def _one_error_line(capsys) -> str:
    captured = capsys.readouterr()
    lines = captured.err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("navsim: error: "), captured.err
    assert "Traceback" not in captured.err and not captured.out
    return lines[0]


@pytest.mark.parametrize(
    ("options", "names"),
    [
        (["--host", "0.0.0.0"], "--token"),
        (["--host", "0.0.0.0", "--protocol", "navila-tcp"], "--protocol http"),
        (["--protocol", "navila-tcp", "--token", "t"], "--token cannot"),
    ],
)
def test_navigator_serve_refuses_an_unsafe_binding_before_serving(options, names, capsys):
    assert main(["navigator", "serve", "forward", "--port", "1", *options]) == 2
    assert names in _one_error_line(capsys)


@pytest.mark.parametrize(("scene", "says"), [("nosuch", "unknown scene 'nosuch'"), ("nosuch.glb", "no such")])
def test_scenes_view_of_an_unknown_scene_or_missing_file_is_one_line(scene, says, tmp_path, capsys):
    assert main(["scenes", "view", scene, "--save", str(tmp_path / "x.rrd")]) == 2
    assert says in _one_error_line(capsys)


@pytest.mark.parametrize("option", ["--episodes", "--workers"])
def test_main_refuses_zero_episodes_or_workers_before_running(option, tmp_path, capsys):
    assert main(["main", option, "0", "--out", str(tmp_path / "main")]) == 2
    assert "must be >= 1" in _one_error_line(capsys)
    assert not (tmp_path / "main").exists()


SERVERS = [
    ["view", "run", "--web"],
    ["scenes", "view", "apt_1000000", "--web"],
    ["navigator", "serve", "forward"],
    ["serve"],
]


@pytest.mark.parametrize("command", SERVERS)
@pytest.mark.parametrize("port", ["70000", "-5", "http"])
def test_a_port_out_of_range_is_refused_by_argparse(command, port, capsys):
    with pytest.raises(SystemExit) as exit_:
        main([*command, "--port", port])
    assert exit_.value.code == 2
    err = capsys.readouterr().err
    assert "argument --port: expected" in err and "Traceback" not in err


@pytest.fixture
def taken_port():
    with socket.socket() as s:
        s.bind((LOOPBACK_HOST, 0))
        s.listen()
        yield s.getsockname()[1]


@pytest.mark.parametrize("command", [["navigator", "serve", "forward"], ["serve"]])
def test_a_taken_port_is_one_line_before_the_server_starts(command, taken_port, tmp_path, capsys):
    args = [*command, "--port", str(taken_port)]
    if command == ["serve"]:
        args += ["--runs-dir", str(tmp_path / "runs")]
    assert main(args) == 2
    assert _one_error_line(capsys) == (
        f"navsim: error: port {taken_port} on 127.0.0.1 is in use: pick another with --port"
    )


@pytest.mark.parametrize(("option", "value"), [("--max-jobs", "-1"), ("--max-workers", "0")])
def test_serve_refuses_negative_jobs_and_no_workers_by_argparse(option, value, capsys):
    with pytest.raises(SystemExit) as exit_:
        main(["serve", option, value])
    assert exit_.value.code == 2
    assert f"argument {option}: expected an integer >= " in capsys.readouterr().err


@pytest.mark.parametrize("body", ["{not json", "{}", '{"config": {}}', "[]"])
def test_report_on_a_damaged_run_json_is_one_line_and_writes_nothing(body, tmp_path, capsys):
    run = tmp_path / "run"
    run.mkdir()
    (run / "run.json").write_text(body)
    assert main(["report", str(run), "--out", str(tmp_path / "report")]) == 2
    assert "unreadable run configuration" in _one_error_line(capsys)
    assert not (tmp_path / "report").exists() and [p.name for p in run.iterdir()] == ["run.json"]


def test_report_on_a_missing_run_creates_no_folder(tmp_path, capsys):
    assert main(["report", str(tmp_path / "nosuch")]) == 2
    assert "not a run folder" in _one_error_line(capsys)
    assert not (tmp_path / "nosuch").exists()


def _recorded_run(root, episode_ids):
    """A run folder as `navsim view` reads it: run.json, one record and one recording per episode."""
    (root / "recordings").mkdir(parents=True)
    (root / "run.json").write_text(json.dumps({"config": {"navigator": "forward", "variants": ["dense"]}}))
    lines = [{"key": f"dense/{e}", "variant": "dense", "episode_id": e, "status": "ok"} for e in episode_ids]
    (root / "episodes.jsonl").write_text("".join(json.dumps(r) + "\n" for r in lines))
    for e in episode_ids:
        (root / "recordings" / f"dense__{e}.rrd").write_bytes(b"")
    return root


@pytest.mark.parametrize("episode", ["99", "abc"])
def test_view_of_an_episode_without_recordings_lists_those_with(episode, tmp_path, capsys):
    run = _recorded_run(tmp_path / "run", [str(i) for i in range(1, 8)])
    assert main(["view", str(run), "--episode", episode, "--web", "--port", "0"]) == 2
    line = _one_error_line(capsys)
    assert f"episode {episode} has no recordings; episodes that have: 1, 2, 3, 4, 5, ... (7 in all)" in line


def test_view_of_a_missing_run_says_so_before_asking_for_a_display(tmp_path, capsys, monkeypatch):
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    assert main(["view", str(tmp_path / "nosuch")]) == 2
    assert "not a run folder" in _one_error_line(capsys)


@pytest.mark.parametrize(
    ("options", "says"),
    [
        (["--max-steps", "0"], "max_steps must be >= 1, got 0"),
        (["--max-steps", "-5"], "max_steps must be >= 1, got -5"),
        (["--rerun", "connect", "notaurl"], "--rerun connect takes a viewer's URL"),
        (["--rerun", "connect", "http://127.0.0.1:9876/proxy"], "got 'http://127.0.0.1:9876/proxy'"),
        (["--rerun", "connect=rerun+http://127.0.0.1:port/proxy"], "--rerun connect takes"),
    ],
)
def test_eval_refuses_no_steps_and_a_malformed_viewer_url_before_creating_the_run(
    options, says, tmp_path, capsys
):
    out = tmp_path / "run"
    assert main(["eval", "--navigator", "forward", "--episodes", "1", *options, "--out", str(out)]) == 2
    assert says in _one_error_line(capsys)
    assert not out.exists()


def test_a_well_formed_viewer_url_is_accepted():
    from navsim.engine.rerun_mode import RerunMode

    for url in ("rerun+http://127.0.0.1:9876/proxy", "rerun://viewer:9876/proxy", "rerun+https://h:1/proxy"):
        assert RerunMode.parse(f"connect {url}").url == url


@pytest.mark.parametrize(
    ("options", "line"),
    [
        (["--dataset", "/nonexistent.json.gz"], "/nonexistent.json.gz: no such file"),
        (
            ["--dataset", "room.glb"],
            "room.glb: a scene file (.glb), not an episodes file (VLN-CE .json or .json.gz)",
        ),
        (["--navigator", "oracle:1"], "'oracle:1': oracle takes no argument; write 'oracle'"),
        (["--episode-ids", "3,"], "episode ids: an empty id in '3,' (expected e.g. 1,2,3)"),
    ],
)
def test_eval_input_errors_say_what_is_wrong_in_one_line(options, line, tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "room.glb").write_bytes(b"glTF")
    out = tmp_path / "run"
    assert main(["eval", "--navigator", "forward", *options, "--out", str(out)]) == 2
    assert _one_error_line(capsys) == f"navsim: error: {line}"
    assert not out.exists()


def test_scenes_build_names_its_own_option_for_an_unknown_split(capsys):
    assert main(["scenes", "build", "--splits", "val_seen,nosuch"]) == 2
    assert _one_error_line(capsys).endswith(f"'nosuch': pass --splits {' or '.join(BUILTIN_SPLITS)}")


@pytest.mark.parametrize(
    ("command", "shown"),
    [
        (["eval"], ["--split SPLIT", "(default: val_unseen)", "(default: 1)", "base of every", "run folder"]),
        (["main"], ["(default: 20)", "(default: 2)", "(default: runs/main)", "(default: save)"]),
        (["study"], ["(default: val_unseen)", "(default: runs/study)"]),
        (["navigator", "serve"], ["(default: 127.0.0.1)", "54321 (navila-tcp)", "(default: http)"]),
        (["serve"], ["comma-separated navigator kinds", "an unknown kind is refused"]),
    ],
)
def test_help_says_what_each_option_is_and_its_default(command, shown, capsys):
    with pytest.raises(SystemExit):
        main([*command, "--help"])
    text = " ".join(capsys.readouterr().out.split())  # argparse wraps lines
    for words in shown:
        assert words in text
    assert "(default: None)" not in text and "(default: False)" not in text


def test_serve_refuses_an_unknown_navigator_kind(capsys):
    with pytest.raises(SystemExit) as exit_:
        main(["serve", "--navigators", "oracle,orcale"])
    assert exit_.value.code == 2
    assert "argument --navigators: unknown navigator kind(s) 'orcale'" in capsys.readouterr().err


def test_scenes_info_refuses_two_datasets(capsys):
    assert main(["scenes", "info", "builtin", "--dataset", "mine.json"]) == 2
    assert _one_error_line(capsys).endswith("two datasets named: builtin and --dataset mine.json; give one")


@pytest.mark.skipif(torch.cuda.is_available(), reason="a machine without CUDA")
@pytest.mark.parametrize("command", [["eval", "--navigator", "reference"], ["study"]])
def test_a_navigator_server_on_cuda_without_a_gpu_is_refused_before_running(command, tmp_path, capsys):
    out = tmp_path / "run"
    assert main([*command, "--navigator-server", "cuda", "--episodes", "1", "--out", str(out)]) == 2
    line = _one_error_line(capsys)
    assert "no CUDA device" in line and line.endswith("pass --navigator-server auto or cpu")
    assert not out.exists()


@pytest.mark.parametrize(
    ("address", "says"),
    [
        ("127.0.0.1:{free}", "no Ray cluster answers at 127.0.0.1:"),
        ("bogus", "expected HOST:PORT"),
        ("127.0.0.1", "expected HOST:PORT"),
        ("ray://127.0.0.1:10001", "Ray Client (ray://) is not supported"),
    ],
)
def test_a_ray_address_that_cannot_work_is_refused_before_running(address, says, tmp_path, capsys):
    out, address = tmp_path / "run", address.format(free=free_port())  # a port chosen at run time
    args = ["eval", "--navigator", "oracle", "--backend", "ray", "--address", address, "--out", str(out)]
    assert main(args) == 2
    assert says in _one_error_line(capsys)
    assert not out.exists()


def test_a_served_navigator_that_reads_privileged_state_is_refused_before_running(tmp_path, capsys):
    out = tmp_path / "run"
    navigator = "py:vla_bridge.oracle:OracleNavigator"  # the oracle, by a name the spec check cannot know
    assert main(["eval", "--navigator", navigator, "--navigator-server", "cpu", "--out", str(out)]) == 2
    line = _one_error_line(capsys)
    assert "privileged state" in line and line.endswith("pass --navigator-server off")
    assert not out.exists()


@pytest.mark.parametrize(
    ("handler", "argv", "line"),
    [
        (
            "eval._eval",
            ["eval", "--navigator", "oracle", "--out", "x"],
            "navsim: interrupted; the same command resumes",
        ),
        ("report._report", ["report", "x"], "navsim: interrupted"),
    ],
)
def test_ctrl_c_is_one_line_and_only_a_run_is_said_to_resume(handler, argv, line, monkeypatch, capsys):
    def interrupted(args):
        raise KeyboardInterrupt

    monkeypatch.setattr(f"navsim.cli.{handler}", interrupted)
    assert main(argv) == 130
    err = capsys.readouterr().err
    assert err.startswith(line) and err.count("\n") == 1 and ("resumes" in err) == ("resumes" in line)
