"""Episode videos decoded with the library that wrote them: frame count, size and duration against the
episode; from kept frames, from recordings and re-rendered; one panel per variant side by side."""

from __future__ import annotations

import shutil

import av
import numpy as np
import pytest

from navsim.cli import main
from navsim.engine.trace import ActionRecord
from navsim.engine.video_compose import (
    DEFAULT_LAYOUT,
    END_CARD_S,
    VIDEO_FPS,
    FloorMap,
    Footage,
    frame_count,
    pose_at,
    video_frames,
)
from navsim.run.results import VIDEOS_DIR, comparison_video_path, load_run, results_of, video_path

MAX_STEPS = 60  # 1.2 s of simulated time: three kept frames an episode


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    """Two oracle episodes with their recordings and the videos `eval --video` wrote as they finished."""
    out = tmp_path_factory.mktemp("video") / "run"
    argv = ["eval", "--navigator", "oracle", "--episodes", "2", "--max-steps", str(MAX_STEPS), "--video"]
    assert main([*argv, "--out", str(out)]) == 0
    return out


def _decoded(path):
    with av.open(str(path)) as container:
        stream = container.streams.video[0]
        frames = [f.to_ndarray(format="rgb24") for f in container.decode(stream)]
        return stream.codec_context.name, stream.codec_context.pix_fmt, frames, container.duration / 1e6


def _episodes(run):
    return results_of(load_run(run)[1])["dense"]


def test_eval_writes_each_episode_as_a_browser_playable_mp4_of_its_length(run):
    episodes = _episodes(run)
    assert len(episodes) == 2
    for episode_id, result in episodes.items():
        path = video_path(run / VIDEOS_DIR, "dense", episode_id)
        codec, pix_fmt, frames, duration_s = _decoded(path)
        sim_time_s = result.metrics["sim_time_s"]
        assert (codec, pix_fmt) == ("h264", "yuv420p")
        assert len(frames) == round(sim_time_s * VIDEO_FPS) + 1 + round(END_CARD_S * VIDEO_FPS)
        assert len(frames) == frame_count(sim_time_s)
        assert frames[0].shape[1::-1] == DEFAULT_LAYOUT.size_px
        assert duration_s == pytest.approx(len(frames) / VIDEO_FPS, abs=1e-3)
        data = path.read_bytes()
        assert data.find(b"moov") < data.find(b"mdat"), "faststart: the index before the media"
        assert result.timings["video_s"] > 0


def test_navsim_video_uses_the_recordings_and_re_renders_without_them(run, tmp_path, capsys):
    copy = tmp_path / "run"
    shutil.copytree(run, copy, ignore=shutil.ignore_patterns(VIDEOS_DIR, ".lock"))
    episode_id = sorted(_episodes(run))[0]
    assert main(["video", str(copy), "--episode", episode_id]) == 0
    assert "recorded frames" in capsys.readouterr().out
    recorded = _decoded(video_path(copy / VIDEOS_DIR, "dense", episode_id))[2]
    assert len(recorded) == len(_decoded(video_path(run / VIDEOS_DIR, "dense", episode_id))[2])
    shutil.rmtree(copy / "recordings")
    assert main(["video", str(copy), "--episode", episode_id]) == 0
    assert "re-rendered from the trajectory" in capsys.readouterr().out
    rendered = _decoded(video_path(copy / VIDEOS_DIR, "dense", episode_id))[2]
    assert len(rendered) == len(recorded)
    camera = slice(0, DEFAULT_LAYOUT.camera_px)
    first_diff = np.abs(rendered[0][camera, camera].astype(int) - recorded[0][camera, camera]).mean()
    assert first_diff < 8, "the start pose re-rendered looks as the run saw it"
    note = slice(DEFAULT_LAYOUT.camera_px, None)
    assert np.abs(rendered[0][:, note].astype(int) - recorded[0][:, note]).max() > 100, "the video says so"


def test_compare_writes_one_video_per_episode_with_a_panel_per_variant(run, tmp_path, capsys):
    copy = tmp_path / "run"
    shutil.copytree(run, copy, ignore=shutil.ignore_patterns(VIDEOS_DIR, ".lock"))
    assert main(["video", str(copy), "--compare", "--camera-px", "384"]) == 0
    for episode_id in _episodes(run):
        frames = _decoded(comparison_video_path(copy / VIDEOS_DIR, episode_id))[2]
        assert frames[0].shape[1] == 384 + DEFAULT_LAYOUT.map_px


def _footage(label: str, sim_time_s: float) -> Footage:
    times = np.arange(0, sim_time_s + 1e-9, 0.5)
    frames = [(float(t), np.full((16, 16, 3), 200, dtype=np.uint8)) for t in times]
    trajectory = np.array([(t, t, 0.0, 0.3, 0.0) for t in np.arange(0, sim_time_s + 1e-9, 0.2)])
    action = ActionRecord(0, 0.0, "move forward 50 cm", "forward", 50, True, (0.5, 0, 0, 1), 0.0, 2.0)
    return Footage(
        label, "go to the wall", (2.0, 0.0), 0.5, np.array([[0.0, 0.0], [2.0, 0.0]]), trajectory,
        [action], frames, {"success": True, "spl": 0.9}, "stop", sim_time_s,
    )  # fmt: skip


def test_variants_play_side_by_side_in_step_and_the_shorter_shows_its_metrics_first():
    floor = FloorMap(np.ones((10, 10), dtype=bool), (-1.0, -1.0), 0.5)
    frames = list(video_frames([_footage("dense", 2.0), _footage("wanda", 1.0)], floor))
    width, height = DEFAULT_LAYOUT.size_px
    assert len(frames) == frame_count(2.0)
    assert frames[0].shape == (height, 2 * width, 3)
    camera = (slice(200, 300), slice(0, 100))  # a corner of the camera panel away from the card's text
    at_1_5_s = frames[15]
    dense = at_1_5_s[camera[0], camera[1]].mean()
    wanda = at_1_5_s[camera[0], width + camera[1].start : width + camera[1].stop].mean()
    assert dense > 150 and wanda < 100, "wanda ended at 1 s: its card dims its last frame"


def test_pose_between_samples_interpolates_through_the_shorter_turn():
    trajectory = np.array([(0.0, 0.0, 0.0, 0.3, 3.0), (1.0, 1.0, 2.0, 0.3, -3.0)])
    xy, yaw = pose_at(trajectory, 0.5)
    assert xy == pytest.approx([0.5, 1.0])
    assert np.cos(yaw) == pytest.approx(-1.0, abs=1e-3), "across +-pi, not through 0"


def test_bad_requests_are_one_line_naming_what_is_wrong(run, tmp_path, capsys):
    assert main(["video", str(run), "--episode", "no-such-episode"]) == 2
    err = capsys.readouterr().err.strip()
    assert "no-such-episode has no finished results; episodes that have: " in err
    assert len(err.splitlines()) == 1
    assert main(["video", str(tmp_path)]) == 2
    assert "not a run folder" in capsys.readouterr().err
    assert main(["video", str(run), "--camera-px", "100"]) == 2
    assert "--camera-px: camera_px must be at least 384" in capsys.readouterr().err
