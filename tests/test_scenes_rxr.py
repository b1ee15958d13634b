"""RxR-CE guide files: every field read and written back, clear errors for bad RxR fields and languages,
counts and selection by language."""

import gzip
import json
import math

import numpy as np
import pytest

from scenes import commands
from scenes.errors import InputError
from scenes.rxr import LANGUAGES, language_counts, parse_languages, select_languages
from scenes.vlnce import EpisodeFormatError, read_episodes, write_episodes
from tests.rxr_fixtures import HINDI, TELUGU, rxr_records, write_guide


def _same_json(a, b) -> bool:
    """Equal as JSON values, NaN equal to NaN (RxR's missing word times)."""
    return json.dumps(a, sort_keys=True) == json.dumps(b, sort_keys=True)


def test_guide_file_keeps_language_instruction_id_and_word_timings(tmp_path):
    records = rxr_records(3)
    f = read_episodes(write_guide(tmp_path, records), convention="habitat")
    by_id = {e.episode_id: e for e in f.episodes}
    hindi, telugu = by_id["2"], by_id["3"]
    assert (hindi.language, hindi.instruction_id, hindi.instruction) == ("hi-IN", "101", HINDI)
    assert (telugu.language, telugu.instruction) == ("te-IN", TELUGU)
    timed = telugu.instruction_fields["timed_instruction"]
    assert len(timed) == len(TELUGU.split()) and math.isnan(timed[-1]["start_time"])
    assert telugu.instruction_fields["annotator_id"] == 9


def test_guide_file_is_written_back_with_every_field_unchanged(tmp_path):
    records = rxr_records(3)
    episodes = read_episodes(write_guide(tmp_path, records), convention="habitat").episodes
    out = write_episodes(tmp_path / "out.json.gz", episodes, "habitat")
    written = json.loads(gzip.decompress(out.read_bytes()))["episodes"]
    for rec, orig in zip(written, records, strict=True):
        assert set(rec) == set(orig)
        assert rec["episode_id"] == orig["episode_id"] and isinstance(rec["episode_id"], str)
        assert _same_json(rec["instruction"], orig["instruction"])
        for key in ("trajectory_id", "scene_id", "info", "goals", "goal_object", "reference_path_length_m"):
            assert rec[key] == orig[key]
        for key in ("start_position", "start_rotation", "reference_path"):
            assert np.allclose(rec[key], orig[key], atol=1e-12)
    assert HINDI in gzip.decompress(out.read_bytes()).decode()  # the script itself, not \\u escapes


def _broken(mutate):
    records = rxr_records(1)
    mutate(records[0]["instruction"])
    return records


BAD_RXR = {
    "unknown language": (
        lambda i: i.__setitem__("language", "fr-FR"),
        "instruction.language",
        "unknown language 'fr-FR' (known: en-IN, en-US, hi-IN, te-IN)",
    ),
    "language not text": (lambda i: i.__setitem__("language", 3), "instruction.language", "got int"),
    "word time as text": (
        lambda i: i["timed_instruction"][2].__setitem__("start_time", "0.8"),
        "instruction.timed_instruction[2].start_time",
        "valid number",
    ),
    "word missing": (
        lambda i: i["timed_instruction"][0].pop("word"),
        "instruction.timed_instruction[0].word",
        "missing",
    ),
    "negative edit distance": (
        lambda i: i.__setitem__("edit_distance", -1.0),
        "instruction.edit_distance",
        "greater than or equal to 0",
    ),
    "instruction id a float": (
        lambda i: i.__setitem__("instruction_id", 1.5),
        "instruction.instruction_id",
        "expected an int or a string, got float",
    ),
}


@pytest.mark.parametrize("case", BAD_RXR, ids=list(BAD_RXR))
def test_a_malformed_rxr_field_names_the_episode_and_the_field_path(tmp_path, case):
    mutate, field, reason = BAD_RXR[case]
    path = write_guide(tmp_path, _broken(mutate))
    with pytest.raises(EpisodeFormatError) as err:
        read_episodes(path, convention="habitat")
    message = str(err.value)
    assert message.startswith(f"{path}: episode 1: field '{field}': ")
    assert reason in message


def test_languages_parse_and_unknown_ones_are_refused_listing_the_known():
    assert parse_languages("en-US,hi-IN") == ("en-US", "hi-IN")
    assert parse_languages(["te-IN"]) == ("te-IN",) and parse_languages(None) == ()
    with pytest.raises(ValueError, match=r"unknown language 'en' \(known: en-IN, en-US, hi-IN, te-IN\)"):
        parse_languages("en")
    with pytest.raises(ValueError, match="languages repeat: hi-IN"):
        parse_languages("hi-IN,hi-IN")


def test_selection_by_language_keeps_order_and_names_a_language_without_episodes(tmp_path):
    episodes = read_episodes(write_guide(tmp_path, rxr_records(5)), convention="habitat").episodes
    chosen = select_languages(episodes, ("te-IN", "en-US"), "guide")
    assert [e.episode_id for e in chosen] == ["1", "3", "4"]
    assert select_languages(episodes, (), "guide") == episodes
    with pytest.raises(InputError, match=r"guide: no episode in language en-IN .*en-US 2, hi-IN 2, te-IN 1"):
        select_languages(episodes, ("en-IN",), "guide")
    assert language_counts(["hi-IN", None, "en-US"]) == {"en-US": 1, "hi-IN": 1, "-": 1}
    assert set(LANGUAGES) >= {"en-US", "hi-IN", "te-IN"}


def test_scenes_info_counts_episodes_per_language(tmp_path):
    path = write_guide(tmp_path, rxr_records(5))
    text = commands.info(path, convention="habitat").text
    assert "  languages: en-US 2, hi-IN 2, te-IN 1" in text
    r2r, rxr = commands.info("builtin").text.split("builtin [rxr_val_unseen]")
    assert "languages" not in r2r  # R2R's splits have none
    assert "  languages: en-US 40" in rxr
