"""The run folder: `run.json` (configuration, versions, seeds), `episodes.jsonl` (one line per finished
episode, flushed and fsynced before the next begins, so a crash loses at most the episode in flight),
`summary.json`. Resuming skips finished episodes and refuses a different configuration. A lock file
(`.lock`, holding the writer's pid) makes sure that one process at a time writes a run folder.
"""

from __future__ import annotations

import errno
import fcntl
import json
import logging
import os
import platform
import shutil
import sys
import threading
from collections.abc import Iterable, Iterator, Mapping
from contextlib import contextmanager
from dataclasses import dataclass, field
from importlib import metadata
from pathlib import Path

from navsim.engine.trace import EpisodeResult
from scenes.errors import InputError
from scenes.files import write_atomic

log = logging.getLogger(__name__)

RUN_FILE = "run.json"
EPISODES_FILE = "episodes.jsonl"
#: the fidelity stage's records (navsim.run.replay): one line per replayed episode and per floor episode
FIDELITY_FILE = "fidelity.jsonl"
SUMMARY_FILE = "summary.json"
RECORDINGS_DIR = "recordings"
#: compressed variants' weights, cached for the run's navigator
VARIANTS_DIR = "variants"
#: `navsim view --compare`'s recordings, apart from the episodes' so that they are not listed as one
COMPARISONS_DIR = "comparisons"
#: episode videos (`navsim video`, `eval --video`); comparisons of variants in its own subfolder
VIDEOS_DIR = "videos"
VIDEO_COMPARISONS_DIR = "comparisons"
LOCK_FILE = ".lock"
STATUS_OK = "ok"
STATUS_ERROR = "error"
#: an error record's flag: the failure was the machine's (no OpenGL, an unreachable server), not a result
INFRASTRUCTURE = "infrastructure"
_REQUIRED_FIELDS = ("key", "variant", "episode_id", "status")
_VERSIONED = ("legnav-bench", "mujoco", "numpy", "torch", "rerun-sdk")


class ConfigMismatchError(InputError):
    """The run folder holds a run with a different configuration; resuming would mix two experiments."""


class RunLockedError(InputError):
    """Another process is writing the run folder; two writers would record the same episodes twice."""


#: run folders this process holds, per thread: (resolved folder, thread id) -> [lock file, depth]
_held: dict[tuple[Path, int], list] = {}


def _holder_pid(lock_path: Path) -> str:
    try:
        return lock_path.read_text().strip() or "unknown"
    except OSError:
        return "unknown"


@contextmanager
def run_lock(root: str | os.PathLike, wait: bool = False) -> Iterator[None]:
    """Hold the run folder's lock (created with the folder). Re-entrant within one thread, so a caller
    that holds it (the service's job) can call `run_eval`, which takes it too. Without `wait`, a folder
    held by another process (or thread) raises RunLockedError naming the holder's pid."""
    root = Path(root)
    root.mkdir(parents=True, exist_ok=True)
    key = (root.resolve(), threading.get_ident())
    if key in _held:
        _held[key][1] += 1
        try:
            yield
        finally:
            _held[key][1] -= 1
        return
    lock_path = root / LOCK_FILE
    handle = open(lock_path, "a+")  # noqa: SIM115 - closed below, after the lock is released
    try:
        try:
            fcntl.flock(handle, fcntl.LOCK_EX if wait else fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError as exc:
            if exc.errno not in (errno.EWOULDBLOCK, errno.EAGAIN):
                raise
            raise RunLockedError(
                f"{root} is being written by another process (pid {_holder_pid(lock_path)}); wait for it "
                "to finish or use another --out folder"
            ) from None
        handle.truncate(0)
        handle.write(f"{os.getpid()}\n")
        handle.flush()
        _held[key] = [handle, 1]
        try:
            yield
        finally:
            del _held[key]
    finally:
        handle.close()  # closing the file releases the lock


def file_stem(text: str) -> str:
    """A name made of what a file name may hold: letters, digits, '-', '_' and '.'; others become '_'."""
    return "".join(c if c.isalnum() or c in "-_." else "_" for c in text)


def video_path(videos_dir: Path, variant: str, episode_id: str) -> Path:
    """An episode's video, named as its recording is."""
    return videos_dir / f"{file_stem(f'{variant}__{episode_id}')}.mp4"


def comparison_video_path(videos_dir: Path, episode_id: str) -> Path:
    """An episode's variants side by side, in a subfolder so that no variant's name can clash with it."""
    return videos_dir / VIDEO_COMPARISONS_DIR / f"{file_stem(episode_id)}.mp4"


def episode_key(variant: str, episode_id: str) -> str:
    return f"{variant}/{episode_id}"


def versions() -> dict[str, str]:
    out = {"python": sys.version.split()[0], "platform": platform.platform()}
    for dist in _VERSIONED:
        try:
            out[dist] = metadata.version(dist)
        except metadata.PackageNotFoundError:
            out[dist] = "absent"
    return out


def _diff(old: Mapping, new: Mapping, prefix: str = "") -> list[str]:
    lines = []
    for key in sorted(set(old) | set(new)):
        a, b = old.get(key, "<absent>"), new.get(key, "<absent>")
        if isinstance(a, Mapping) and isinstance(b, Mapping):
            lines += _diff(a, b, f"{prefix}{key}.")
        elif a != b:
            lines.append(f"{prefix}{key}: {a!r} in the folder, {b!r} now")
    return lines


@dataclass
class LoadReport:
    """What reading `episodes.jsonl` found: the good records and the lines it had to skip."""

    records: list[dict] = field(default_factory=list)
    skipped: list[str] = field(default_factory=list)
    torn_tail: bool = False


def read_episodes(path: Path) -> LoadReport:
    """Parse `episodes.jsonl`. A last line without its newline is a write torn by a crash: discarded.
    A malformed line elsewhere is reported (file, line, what is wrong) and skipped; the others go on.
    A later record of an episode whose record is an error is its retry and replaces it; any other second
    record of an episode is reported and skipped: each episode counts once."""
    report = LoadReport()
    first_line: dict[str, int] = {}
    position: dict[str, int] = {}
    if not path.exists():
        return report
    data = path.read_bytes()
    lines = data.split(b"\n")
    tail = lines.pop()  # after the last newline: empty when the file ends cleanly
    if tail.strip():
        report.torn_tail = True
        report.skipped.append(f"{path}: line {len(lines) + 1}: torn last line ({len(tail)} bytes) discarded")
    for number, raw in enumerate(lines, start=1):
        if not raw.strip():
            continue
        try:
            record = json.loads(raw)
        except json.JSONDecodeError as exc:
            report.skipped.append(f"{path}: line {number}: not JSON ({exc.msg})")
            continue
        if not isinstance(record, dict):
            report.skipped.append(f"{path}: line {number}: not a JSON object")
            continue
        missing = [f for f in _REQUIRED_FIELDS if f not in record]
        if missing:
            report.skipped.append(f"{path}: line {number}: missing field(s) {', '.join(missing)}")
            continue
        key = str(record["key"])
        if key in position and report.records[position[key]].get("status") == STATUS_ERROR:
            first_line[key] = number
            report.records[position[key]] = record
            continue
        if key in first_line:
            report.skipped.append(f"{path}: line {number}: episode {key} repeats line {first_line[key]}")
            continue
        first_line[key], position[key] = number, len(report.records)
        report.records.append(record)
    return report


class RecordLog:
    """An append-only JSONL file of records (key, variant, episode_id, status), each fsynced as written."""

    def __init__(self, path: Path):
        self.path = path
        self._records: dict[str, dict] = {}

    def load(self, report: LoadReport | None = None) -> None:
        """Read the file, or take the `report` of it already read (a torn last line is dropped from the
        file), reporting the lines it skips."""
        report = read_episodes(self.path) if report is None else report
        for line in report.skipped:
            log.warning("%s", line)
        if report.torn_tail:
            data = self.path.read_bytes()
            with open(self.path, "r+b") as f:
                f.truncate(data.rfind(b"\n") + 1)
                f.flush()
                os.fsync(f.fileno())
        self._records = {r["key"]: r for r in report.records}

    def finished(self) -> set[str]:
        """Keys already recorded (errors included: they are not rerun silently), but for those an
        infrastructure failure ended, which a resume runs again."""
        return {k for k, r in self._records.items() if not r.get("error", {}).get(INFRASTRUCTURE)}

    def errored(self) -> set[str]:
        """Keys of the records that are errors: what a retry runs again."""
        return {k for k, r in self._records.items() if r["status"] == STATUS_ERROR}

    def records(self) -> list[dict]:
        return list(self._records.values())

    def append(self, record: Mapping) -> None:
        """Append one record and make it durable before returning; one recorded as an error may be
        appended again (its retry, which replaces it)."""
        if record["key"] in self._records and self._records[record["key"]]["status"] != STATUS_ERROR:
            raise ValueError(f"{self.path}: episode {record['key']} is already recorded")
        line = json.dumps(record, sort_keys=True, allow_nan=True) + "\n"
        with open(self.path, "a", encoding="utf-8") as f:
            f.write(line)
            f.flush()
            os.fsync(f.fileno())
        self._records[record["key"]] = dict(record)


class RunStore:
    """One run folder. `open(config)` creates it or checks that it holds the same configuration."""

    def __init__(self, root: str | os.PathLike):
        self.root = Path(root)
        self.episodes = RecordLog(self.root / EPISODES_FILE)
        self.fidelity = RecordLog(self.root / FIDELITY_FILE)

    @property
    def episodes_path(self) -> Path:
        return self.episodes.path

    @property
    def recordings_dir(self) -> Path:
        return self.root / RECORDINGS_DIR

    @property
    def videos_dir(self) -> Path:
        return self.root / VIDEOS_DIR

    def open(self, config: Mapping, seeds: Mapping | None = None) -> None:
        """Create the folder, or resume it: refuse if its configuration differs; drop a torn last line."""
        self.root.mkdir(parents=True, exist_ok=True)
        run_path = self.root / RUN_FILE
        config = json.loads(json.dumps(config))  # normalise (tuples -> lists) before comparing
        report = read_episodes(self.episodes_path)
        if run_path.exists() and not self._taken_over(run_path, config, report):
            differences = _diff(read_run_body(run_path)["config"], config)
            if differences:
                raise ConfigMismatchError(
                    f"{self.root} holds a run with a different configuration; resuming would mix "
                    "two experiments. Use another --out folder, or the same options. Differences:\n  "
                    + "\n  ".join(differences)
                )
        else:
            body = {"config": config, "seeds": dict(seeds or {}), "versions": versions()}
            write_atomic(run_path, json.dumps(body, indent=2, sort_keys=True))
        self.episodes.load(report)
        self.fidelity.load()

    def _taken_over(self, run_path: Path, config: Mapping, report: LoadReport) -> bool:
        """A run that failed before recording any episode (a model that would not load) holds no result:
        the corrected command takes its folder over, dropping the variants it cached for the old one."""
        if report.records or report.skipped or read_episodes(self.fidelity.path).records:
            return False
        if not _diff(read_run_body(run_path)["config"], config):
            return False
        log.warning("%s: no episode recorded under its configuration: this run takes it over", self.root)
        shutil.rmtree(self.root / VARIANTS_DIR, ignore_errors=True)
        return True

    def finished(self) -> set[str]:
        """Keys of episodes already recorded (RecordLog.finished)."""
        return self.episodes.finished()

    def errored(self) -> set[str]:
        """Keys of the recorded episodes that ended in an error: what a retry runs again."""
        return self.episodes.errored()

    def records(self) -> list[dict]:
        return self.episodes.records()

    def append(self, record: Mapping) -> None:
        """Append one finished episode and make it durable before returning (RecordLog.append)."""
        self.episodes.append(record)

    def write_summary(self, summary: Mapping) -> Path:
        path = self.root / SUMMARY_FILE
        write_atomic(path, json.dumps(summary, indent=2, sort_keys=True))
        return path

    def config(self) -> dict:
        return read_run_body(self.root / RUN_FILE)["config"]


def read_run_body(run_path: Path, required: tuple[str, ...] = ()) -> dict:
    """run.json's body, refused in one line when it is not JSON or has no configuration object (a damaged
    or hand-edited folder) or lacks a `required` field of it, so that eval, report and view say the same."""
    try:
        body = json.loads(run_path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise ConfigMismatchError(f"{run_path}: unreadable run configuration ({exc})") from exc
    if not isinstance(body, dict) or not isinstance(body.get("config"), dict):
        raise ConfigMismatchError(f"{run_path}: unreadable run configuration (no 'config' object)")
    missing = [key for key in required if key not in body["config"]]
    if missing:
        raise ConfigMismatchError(f"{run_path}: unreadable run configuration (no {', '.join(missing)})")
    return body


def load_run(root: str | os.PathLike, required: tuple[str, ...] = ("variants",)) -> tuple[dict, list[dict]]:
    """Read a finished or partial run folder without writing to it (reports, viewers), refusing one whose
    configuration lacks a `required` field."""
    root = Path(root)
    run_path = root / RUN_FILE
    if not run_path.exists():
        raise FileNotFoundError(f"{root}: not a run folder (no {RUN_FILE})")
    report = read_episodes(root / EPISODES_FILE)
    for line in report.skipped:
        log.warning("%s", line)
    return read_run_body(run_path, required), report.records


def load_fidelity(root: str | os.PathLike) -> list[dict]:
    """The fidelity stage's records of a run folder, without writing to it (none: an empty list)."""
    report = read_episodes(Path(root) / FIDELITY_FILE)
    for line in report.skipped:
        log.warning("%s", line)
    return report.records


def split_by_status(records: Iterable[Mapping]) -> tuple[list[Mapping], list[Mapping]]:
    ok, errors = [], []
    for r in records:
        (ok if r["status"] == STATUS_OK else errors).append(r)
    return ok, errors


def recording_path(recordings_dir: Path, variant: str, episode_id: str) -> Path:
    return recordings_dir / f"{file_stem(f'{variant}__{episode_id}')}.rrd"



def results_of(records: list[dict]) -> dict[str, dict[str, EpisodeResult]]:
    """variant -> episode id -> result, for the finished (non-error) records."""
    out: dict[str, dict[str, EpisodeResult]] = {}
    for r in records:
        if r["status"] == STATUS_OK:
            out.setdefault(r["variant"], {})[r["episode_id"]] = EpisodeResult.from_json(r["result"])
    return out
