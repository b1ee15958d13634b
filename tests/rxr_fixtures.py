"""A small RxR_VLNCE_v0 guide file, made from built-in episodes (so its scenes build and its episodes run):
RxR's instruction fields, string episode ids, no convention field, English, Hindi and Telugu text."""

from __future__ import annotations

import copy
import gzip
import json
import math
from pathlib import Path

from scenes.builtin import BUILTIN_DIR
from vla_bridge.actions import STOP, NavAction
from vla_bridge.navigator import Navigator
from vla_bridge.observation import Observation

HINDI = "सीधे आगे बढ़ें और रसोई में प्रवेश करें, फिर हरे पौधे के पास रुकें।"
TELUGU = "నేరుగా ముందుకు నడవండి, వంటగదిలోకి ప్రవేశించి, ఆకుపచ్చ మొక్క దగ్గర ఆగండి."
#: the fixture's languages, one episode each in turn
LANGUAGES = ("en-US", "hi-IN", "te-IN")


def _timed(text: str) -> list[dict]:
    """One entry per word at 0.4 s a word; the last word's times are NaN, as RxR has for some words."""
    words = text.split()
    timed = [{"word": w, "start_time": 0.4 * i, "end_time": 0.4 * i + 0.35} for i, w in enumerate(words)]
    timed[-1] = {"word": words[-1], "start_time": math.nan, "end_time": math.nan}
    return timed


def rxr_records(n: int) -> list[dict]:
    """The first n built-in val_unseen episodes as RxR guide records."""
    doc = json.loads(gzip.decompress((BUILTIN_DIR / "val_unseen.json.gz").read_bytes()))
    records = []
    for k, source in enumerate(doc["episodes"][:n]):
        record = copy.deepcopy(source)
        language = LANGUAGES[k % len(LANGUAGES)]
        text = {"hi-IN": HINDI, "te-IN": TELUGU}.get(language, source["instruction"]["instruction_text"])
        record["episode_id"] = str(source["episode_id"])
        record["instruction"] = {
            "instruction_id": 100 + k,
            "instruction_text": text,
            "language": language,
            "annotator_id": 7 + k,
            "edit_distance": 0.05 * k,
            "timed_instruction": _timed(text),
        }
        records.append(record)
    return records


def write_guide(root: Path, records: list[dict], split: str = "val_unseen") -> Path:
    """`{root}/{split}/{split}_guide.json.gz` (and its `_gt` file, which the reader does not need)."""
    folder = root / split
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / f"{split}_guide.json.gz"
    path.write_bytes(gzip.compress(json.dumps({"episodes": records}).encode()))
    gt = {r["episode_id"]: {"locations": r["reference_path"], "forward_steps": 3} for r in records}
    (folder / f"{split}_guide_gt.json.gz").write_bytes(gzip.compress(json.dumps(gt).encode()))
    return path


#: the instructions the echo navigator was given, in order (the run is in process: one worker, one variant)
RECEIVED: list[str] = []


class _Echo(Navigator):
    """Keeps each instruction it is given and stops at once."""

    def act(self, observation: Observation) -> NavAction:
        RECEIVED.append(observation.instruction)
        return STOP


def echo() -> Navigator:
    """`py:tests.rxr_fixtures:echo`."""
    return _Echo()


class _Recorder(Navigator):
    """Writes each instruction it is given as the hex of its UTF-8 bytes, one a line, and stops at once:
    what a navigator in another process (a service's worker) received, byte for byte."""

    def __init__(self, path: str):
        self.path = Path(path)

    def act(self, observation: Observation) -> NavAction:
        with self.path.open("a", encoding="ascii") as f:
            f.write(observation.instruction.encode("utf-8").hex() + "\n")
        return STOP


def recorder(path: str) -> Navigator:
    """`py:tests.rxr_fixtures:recorder?path=FILE`."""
    return _Recorder(path)


def received(path: Path) -> list[str]:
    """The instructions a `recorder` wrote, decoded."""
    return [bytes.fromhex(line).decode("utf-8") for line in path.read_text(encoding="ascii").split()]
