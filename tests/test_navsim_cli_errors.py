"""A user's mistakes on the `navsim` command line: one `navsim: error:` line, exit status 2, before any
work starts (no episode runs in these tests)."""

import pytest

from navsim.cli import main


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
