"""NaVILA's frame-history rule and prompt."""

from __future__ import annotations

import numpy as np
import pytest

from vla_bridge.history import NUM_FRAMES, select_frames
from vla_bridge.prompt import NAVILA_PROMPT_TEMPLATE, prompt_parts, prompt_text, validate_template


def numbered(n: int) -> tuple[np.ndarray, ...]:
    """Frames whose every pixel is their 1-based index (uint16, to count past 255), so a selection can be
    read back."""
    return tuple(np.full((2, 3, 3), i + 1, dtype=np.uint16) for i in range(n))


def ids(selected) -> list[int]:
    return [int(f[0, 0, 0]) for f in selected]  # 0 = black padding


def navila_bench_indices(n: int) -> list[int]:
    """NaVILA-Bench's client, written its own way: pad to 8, then int(i * (n - 1) / 7) plus the last."""
    padded = max(n, 8)
    return [int(i * (padded - 1) / 7) for i in range(7)] + [padded - 1]


@pytest.mark.parametrize("n", [1, 2, 7, 8, 9, 10, 15, 16, 22, 50, 101, 1000])
def test_selection_matches_navila_for_any_history_length(n):
    padding = max(0, 8 - n)
    expected = [i - padding + 1 if i >= padding else 0 for i in navila_bench_indices(n)]
    assert ids(select_frames(numbered(n))) == expected


def test_short_history_is_padded_in_front_with_black_frames_of_the_current_shape():
    selected = select_frames(numbered(3))
    assert ids(selected) == [0, 0, 0, 0, 0, 1, 2, 3]
    assert all(f.shape == (2, 3, 3) and f.dtype == np.uint16 for f in selected)


def test_current_frame_is_last_and_not_repeated_among_the_history():
    for n in (8, 9, 30, 500):
        chosen = ids(select_frames(numbered(n)))
        assert chosen[-1] == n
        assert n not in chosen[:-1]
        assert chosen[:-1] == sorted(chosen[:-1]) and chosen[0] == 1  # oldest first, from the very start


def test_long_history_is_spread_evenly():
    assert ids(select_frames(numbered(71))) == [1, 11, 21, 31, 41, 51, 61, 71]


def test_other_frame_counts_and_bad_input():
    assert len(select_frames(numbered(20), num_frames=4)) == 4
    assert len(select_frames(numbered(20))) == NUM_FRAMES
    with pytest.raises(ValueError, match="at least the current frame"):
        select_frames(())
    with pytest.raises(ValueError, match="num_frames"):
        select_frames(numbered(3), num_frames=1)


def test_prompt_is_navilas_with_seven_history_slots_and_the_current_one():
    text = prompt_text(prompt_parts("Walk into the kitchen."), "<image>")
    assert text == (
        "Imagine you are a robot programmed for navigation tasks. You have been given a video of historical "
        "observations " + "<image>\n" * 7 + ", and current observation <image>\n. "
        'Your assigned task is: "Walk into the kitchen." Analyze this series of images to decide your next '
        "action, which could be turning left or right by a specific degree, moving forward a certain "
        "distance, or stop if the task is completed."
    )


def test_prompt_parts_keep_the_instruction_in_text():
    parts = prompt_parts("look at <image> here", "{history}|{current}|{instruction}", num_history=2)
    assert [p["type"] for p in parts] == ["image", "text", "image", "text", "image", "text"]
    assert parts[-1]["text"] == "|look at <image> here"
    assert sum(p["type"] == "image" for p in prompt_parts("x")) == 8


@pytest.mark.parametrize(
    "template",
    [
        "{history} {instruction}",
        "{history} {current} {current} {instruction}",
        "{history} {current} {x}",
        "{",
    ],
)
def test_bad_templates_are_refused(template):
    with pytest.raises(ValueError, match="prompt template"):
        validate_template(template)
    validate_template(NAVILA_PROMPT_TEMPLATE)
