"""Roll-out records saved for later training runs come back as they were; files that are not ours, or that
contradict themselves, are refused by name."""

import dataclasses

import numpy as np
import pytest

from navsim.train.demos import EpisodeRecord
from navsim.train.record_store import load_record_dir, load_records, save_records


def _record(index: int, frames: int, queries: int) -> EpisodeRecord:
    rng = np.random.default_rng(index)
    return EpisodeRecord(
        episode_id=f"train-{index}",
        scene_id=f"apartment-{index % 2}",
        instruction=f"walk into the kitchen number {index}",
        frames=rng.integers(0, 256, (frames, 8, 8, 3), dtype=np.uint8),
        query_frame_counts=np.arange(1, queries + 1),
        labels=tuple(f"The next action is move forward {25 * (k + 1)} cm" for k in range(queries)),
        success=index % 2 == 0,
        final_distance_m=0.25 * index,
        collisions=index,
        learner_actions=queries - 1,
        invalid_actions=index % 3,
    )


def _assert_same(a: EpisodeRecord, b: EpisodeRecord) -> None:
    for field in dataclasses.fields(EpisodeRecord):
        x, y = getattr(a, field.name), getattr(b, field.name)
        if isinstance(x, np.ndarray):
            np.testing.assert_array_equal(x, y)
        else:
            assert x == y and type(x) is type(y), field.name


def test_records_round_trip_through_a_file(tmp_path):
    records = [_record(0, 3, 2), _record(1, 5, 4), _record(2, 1, 1)]
    path = tmp_path / "pool" / "run.npz"
    save_records(records, path)
    back = load_records(path)
    assert len(back) == 3
    for a, b in zip(records, back, strict=True):
        _assert_same(a, b)
    assert [p.name for p in path.parent.iterdir()] == ["run.npz"]  # the partial file was renamed


def test_a_folder_is_read_in_name_order_and_a_missing_one_is_empty(tmp_path):
    save_records([_record(5, 2, 1)], tmp_path / "b.npz")
    save_records([_record(3, 2, 1), _record(4, 2, 1)], tmp_path / "a.npz")
    (tmp_path / "notes.txt").write_text("not a record file")
    records, names = load_record_dir(tmp_path)
    assert names == ["a.npz", "b.npz"]
    assert [r.episode_id for r in records] == ["train-3", "train-4", "train-5"]
    assert load_record_dir(tmp_path / "absent") == ([], [])


def test_a_file_that_is_not_a_record_file_is_refused_by_name(tmp_path):
    path = tmp_path / "weights.npz"
    np.savez(path, w=np.zeros(3))
    with pytest.raises(ValueError, match=r"weights\.npz: not a record file, missing field\(s\) format_"):
        load_records(path)


def test_a_file_cut_short_is_refused_by_name(tmp_path):
    path = tmp_path / "cut.npz"
    save_records([_record(0, 4, 2)], path)
    path.write_bytes(path.read_bytes()[:200])
    with pytest.raises(ValueError, match=r"cut\.npz: not a readable record file"):
        load_records(path)


def test_query_frame_counts_beyond_the_frames_name_the_record(tmp_path):
    bad = dataclasses.replace(_record(1, 2, 2), query_frame_counts=np.array([1, 3]))
    path = tmp_path / "bad.npz"
    save_records([_record(0, 2, 1), bad], path)
    message = r"bad\.npz: record 1 \(train-1\): field query_frame_counts must lie in 1\.\.2"
    with pytest.raises(ValueError, match=message):
        load_records(path)


def test_a_truncated_field_is_refused_by_name(tmp_path):
    path = tmp_path / "cut.npz"
    save_records([_record(0, 2, 2), _record(1, 2, 2)], path)
    with np.load(path) as stored:
        arrays = {k: stored[k] for k in stored.files}
    arrays["labels"] = arrays["labels"][:3]
    np.savez(path, **arrays)
    with pytest.raises(ValueError, match=r"cut\.npz: field labels has 3 entries, query_counts sums to 4"):
        load_records(path)


def test_an_empty_batch_is_not_written(tmp_path):
    with pytest.raises(ValueError, match="no records to save"):
        save_records([], tmp_path / "empty.npz")
    assert not list(tmp_path.iterdir())
