"""RxR runs end to end: choosing languages, the records' language and instruction id, the text reaching
the navigator intact, the report's by-language table, bad language options."""

import json

import pytest

from navsim.cli import main
from navsim.report import REPORT_MD
from navsim.results import read_episodes
from navsim.runner import eval_spec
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
