"""RxR runs end to end: choosing languages, the records' language and instruction id, the text reaching
the navigator intact, the report's by-language table, bad language options."""

import json

import pytest

from navsim.cli import main
from navsim.report.tables import REPORT_MD
from navsim.run.results import read_episodes
from navsim.run.spec import eval_spec
from tests import rxr_fixtures
from tests.rxr_fixtures import HINDI, TELUGU, rxr_records, write_guide

LONG = ("बाएँ मुड़ें और गलियारे से होते हुए आगे बढ़ें " * 100)[:4000]  # a 4,000-character instruction


@pytest.fixture
def guide(tmp_path):
    records = rxr_records(4)
    records[3]["instruction"]["instruction_text"] = LONG
    records[3]["instruction"]["language"] = "hi-IN"
    return write_guide(tmp_path / "RxR_VLNCE_v0", records)


def _eval(guide, out, *options):
    args = ["eval", "--navigator", "py:tests.rxr_fixtures:echo", "--dataset", str(guide)]
    args += ["--convention", "habitat", "--max-steps", "5", "--rerun", "off", "--out", str(out), *options]
    return main(args)


def test_a_language_run_runs_those_episodes_and_records_their_language(guide, tmp_path, capsys):
    rxr_fixtures.RECEIVED.clear()
    out = tmp_path / "run"
    assert _eval(guide, out, "--languages", "hi-IN,te-IN") == 0
    records = sorted(read_episodes(out / "episodes.jsonl").records, key=lambda r: r["episode_id"])
    assert [(r["episode_id"], r["language"], r["instruction_id"]) for r in records] == [
        ("2", "hi-IN", "101"),
        ("3", "te-IN", "102"),
        ("4", "hi-IN", "103"),
    ]
    assert set(rxr_fixtures.RECEIVED) == {HINDI, TELUGU, LONG}  # byte for byte, the long one whole
    assert json.loads((out / "run.json").read_text())["config"]["languages"] == ["hi-IN", "te-IN"]
    report = (out / REPORT_MD).read_text()
    assert "| dense | hi-IN | 2 | 0 |" in report and "| dense | te-IN | 1 | 0 |" in report
    capsys.readouterr()
    assert _eval(guide, out, "--languages", "hi-IN") == 2  # another selection is another run
    assert "holds a run with a different configuration" in capsys.readouterr().err


@pytest.mark.parametrize(
    ("options", "says"),
    [
        (["--languages", "hi"], "navsim: error: unknown language 'hi' (known: en-IN, en-US, hi-IN, te-IN)"),
        (["--languages", "en-IN"], "no episode in language en-IN (field 'instruction.language'"),
        (["--languages", "hi-IN", "--episode-ids", "2"], "languages and episode_ids"),
    ],
)
def test_bad_language_options_are_refused_before_the_run_starts(guide, tmp_path, capsys, options, says):
    out = tmp_path / "run"
    assert _eval(guide, out, *options) == 2
    assert says in capsys.readouterr().err
    assert not out.exists()


def test_languages_are_in_the_identity_only_when_chosen():
    assert "languages" not in eval_spec(navigator="forward").identity()
    spec = eval_spec(navigator="forward", languages="te-IN")
    assert spec.languages == ("te-IN",) and spec.identity()["languages"] == ("te-IN",)


def test_an_rxr_dataset_runs_under_rxr_habitats_limits_unless_told_otherwise(guide):
    from navsim.engine.episode import LoopConfig, rxr_max_steps
    from scenes.rxr import RXR_SUCCESS_DISTANCE_M

    rxr = eval_spec(navigator="forward", dataset=str(guide), convention="habitat")
    assert rxr_max_steps() == 12_500  # RxR-Habitat's 500 actions of 0.25 m at 0.5 m/s, 50 Hz
    assert (rxr.loop.max_steps, rxr.loop.success_distance_m) == (rxr_max_steps(), RXR_SUCCESS_DISTANCE_M)
    assert rxr.identity()["loop"]["success_distance_m"] == RXR_SUCCESS_DISTANCE_M
    builtin = eval_spec(navigator="forward", split="rxr_val_unseen")
    assert builtin.loop.max_steps == rxr_max_steps()
    told = eval_spec(
        navigator="forward", dataset=str(guide), convention="habitat", max_steps=40, success_distance_m=1.5
    )
    assert (told.loop.max_steps, told.loop.success_distance_m) == (40, 1.5)
    r2r = eval_spec(navigator="forward")
    assert (r2r.loop.max_steps, r2r.loop.success_distance_m) == (LoopConfig.max_steps, None)
    assert "success_distance_m" not in r2r.identity()["loop"]  # R2R folders written before it resume


def test_the_success_distance_decides_success(guide, tmp_path):
    out = tmp_path / "run"
    assert _eval(guide, out, "--episode-ids", "1", "--success-distance", "50") == 0
    config = json.loads((out / "run.json").read_text())["config"]
    assert config["loop"]["success_distance_m"] == 50.0 and config["loop"]["max_steps"] == 5
    (record,) = read_episodes(out / "episodes.jsonl").records
    assert record["result"]["metrics"]["success"]  # stopped at once: within 50 m
    assert _eval(guide, tmp_path / "rxr", "--episode-ids", "1") == 0
    (record,) = read_episodes(tmp_path / "rxr" / "episodes.jsonl").records
    metrics = record["result"]["metrics"]
    assert not metrics["success"] and metrics["distance_to_goal_m"] > 3.0  # RxR's 3 m


def test_a_bad_success_distance_is_refused_naming_it(guide, tmp_path, capsys):
    assert _eval(guide, tmp_path / "run", "--success-distance", "-1") == 2
    assert "success_distance_m must be a positive number of metres, got -1.0" in capsys.readouterr().err
