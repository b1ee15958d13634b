"""NaVILA's text protocol: what real and degenerate model outputs parse to, and the command table."""

from __future__ import annotations

import math

import pytest

from vla_bridge.actions import (
    ACTION_COMMANDS,
    INVALID_ACTION_COMMAND,
    MAX_PARSED_TEXT_CHARS,
    STOP,
    ActionKind,
    NavAction,
    forward,
    parse_action,
    turn,
)

F, L, R, S = ActionKind.FORWARD, ActionKind.TURN_LEFT, ActionKind.TURN_RIGHT, ActionKind.STOP


@pytest.mark.parametrize(
    ("text", "kind", "amount"),
    [
        # what NaVILA's released model answers
        ("The next action is move forward 75 cm.", F, 75),
        ("The next action is move forward 25 cm", F, 25),
        ("The next action is turn left 30 degrees.", L, 30),
        ("The next action is turn right 45 degrees", R, 45),
        ("The next action is stop.", S, 0),
        # bare forms and formatting drift
        ("move forward 50 cm", F, 50),
        ("Move Forward 50cm", F, 50),
        ("turn right 15 degree", R, 15),
        ("TURN LEFT 45 DEGREES", L, 45),
        ("  \n\tThe next action is turn left 15 degrees.\n</s>", L, 15),
        ("stop", S, 0),
        ("I have arrived, so I will STOP here.", S, 0),
        # amounts off the grid snap to the nearest of 25/50/75 cm and 15/30/45 degrees
        ("The next action is move forward 60 cm", F, 50),
        ("The next action is move forward 68 cm", F, 75),
        ("The next action is move forward 300 cm", F, 75),
        ("The next action is move forward 0 cm", F, 25),
        ("The next action is move forward 62.5 cm", F, 50),  # a tie goes to the shorter step
        ("The next action is turn left 90 degrees", L, 45),
        ("The next action is turn right 20 degrees", R, 15),
        ("The next action is turn right 1000000 degrees", R, 45),
        # missing or unreadable amounts default to the smallest step
        ("The next action is move forward", F, 25),
        ("The next action is move forward a bit", F, 25),
        ("The next action is move forward -50 cm", F, 25),
        ("The next action is turn left", L, 15),
        ("The next action is turn right by some degrees", R, 15),
        # NaVILA's order: stop, then forward, then left, then right, wherever they are in the text
        ("Do not stop; move forward 75 cm", S, 0),
        ("turn left 30 degrees and then move forward 50 cm", F, 50),
        ("turn right 45 degrees, then turn left 15 degrees", L, 15),
        # repeated tokens, as a pruned model emits them
        ("move forward move forward move forward move forward", F, 25),
        ("The next action is turn turn turn left left left 30 degrees", L, 15),
        ("The next action is turn left 30 degrees degrees degrees degrees", L, 30),
    ],
)
def test_parse_real_looking_outputs(text, kind, amount):
    action = parse_action(text)
    assert action.parsed
    assert (action.kind, action.amount) == (kind, amount)
    assert action.raw_text == text


@pytest.mark.parametrize(
    "text",
    [
        "",
        "   \n ",
        "75",
        "75 75 75 75 25 50",
        "25 cm 45 degrees",
        "the the the the the the the the the the",
        "<unk><unk><unk><unk>",
        "forward forward forward",  # no "move", as NaVILA requires
        "left left right right",
        "The next action is",
        "La siguiente acción es avanzar 75 cm",
        "下一步动作是向前移动75厘米",
        "Следующее действие: повернуть налево на 30 градусов",
        "movement forwardly 75 cm",
        "stopping is not an option",  # "stop" only as a whole word
        "nonstop motion",
    ],
)
def test_garbage_is_an_invalid_action(text):
    action = parse_action(text)
    assert not action.parsed
    assert action.raw_text == text
    assert action.to_command() == INVALID_ACTION_COMMAND


def test_non_string_output_is_invalid_not_an_exception():
    action = parse_action(None)  # a broken decoder can hand back None
    assert not action.parsed
    assert action.raw_text == ""


def test_very_long_text_is_parsed_from_its_head_only():
    head = "The next action is turn right 30 degrees. "
    long_text = head + "blah " * 200_000
    action = parse_action(long_text)
    assert (action.parsed, action.kind, action.amount) == (True, R, 30)
    assert action.raw_text == long_text  # kept whole for the record
    buried = "blah " * (MAX_PARSED_TEXT_CHARS // 5 + 10) + "stop"
    assert not parse_action(buried).parsed


def test_very_long_number_does_not_raise():
    action = parse_action("move forward " + "9" * 4000 + " cm")
    assert (action.kind, action.amount) == (F, 75)


def test_every_action_round_trips_through_the_text_navila_writes():
    actions = [forward(cm) for cm in (25, 50, 75)]
    actions += [turn(deg, left) for deg in (15, 30, 45) for left in (True, False)]
    actions.append(STOP)
    assert len({a.to_text() for a in actions}) == 10
    for action in actions:
        back = parse_action(action.to_text())
        assert (back.kind, back.amount, back.parsed) == (action.kind, action.amount, True)


def test_formatter_writes_navila_sentences():
    assert forward(75).to_text() == "The next action is move forward 75 cm"
    assert turn(30, left=True).to_text() == "The next action is turn left 30 degrees"
    assert turn(45, left=False).to_text() == "The next action is turn right 45 degrees"
    assert STOP.to_text() == "The next action is stop"


def test_unparsed_action_formats_as_the_models_own_text():
    assert parse_action("gibberish 42").to_text() == "gibberish 42"


def test_builders_snap_amounts():
    assert forward(40).amount == 50
    assert turn(100, left=True) == NavAction(L, 45)


def test_a_parsed_action_must_be_one_navila_can_write():
    with pytest.raises(ValueError, match="forward 33"):
        NavAction(F, 33)


# NaVILA's legged benchmark table (arXiv:2412.04453), row by row: (vx m/s, vy m/s, wz rad/s), duration s
NAVILA_TABLE = {
    (F, 25): ((0.5, 0.0, 0.0), 0.5),
    (F, 50): ((0.5, 0.0, 0.0), 1.0),
    (F, 75): ((0.5, 0.0, 0.0), 1.5),
    (L, 15): ((0.0, 0.0, math.pi / 6), 0.5),
    (L, 30): ((0.0, 0.0, math.pi / 6), 1.0),
    (L, 45): ((0.0, 0.0, math.pi / 6), 1.5),
    (R, 15): ((0.0, 0.0, -math.pi / 6), 0.5),
    (R, 30): ((0.0, 0.0, -math.pi / 6), 1.0),
    (R, 45): ((0.0, 0.0, -math.pi / 6), 1.5),
    (S, 0): ((0.0, 0.0, 0.0), 0.0),
}


@pytest.mark.parametrize(("key", "expected"), NAVILA_TABLE.items(), ids=lambda v: str(v))
def test_to_command_follows_the_legged_benchmark_table(key, expected):
    command = NavAction(*key).to_command()
    velocity, duration_s = expected
    assert command.as_tuple() == pytest.approx(velocity)
    assert command.duration_s == pytest.approx(duration_s)


def test_command_table_covers_exactly_the_navila_actions():
    assert set(ACTION_COMMANDS) == set(NAVILA_TABLE)


def test_command_moves_the_amount_the_action_names():
    for (kind, amount), command in ACTION_COMMANDS.items():
        if kind is F:
            assert command.vx_mps * command.duration_s == pytest.approx(amount / 100)
        elif kind in (L, R):
            assert abs(command.wz_radps) * command.duration_s == pytest.approx(math.radians(amount))


def test_invalid_text_drives_forward_half_a_metre_per_second_for_half_a_second():
    assert INVALID_ACTION_COMMAND.as_tuple() == (0.5, 0.0, 0.0)
    assert INVALID_ACTION_COMMAND.duration_s == 0.5
