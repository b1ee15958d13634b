"""Jobs and their states in SQLite (WAL, so the job processes write progress while the API reads).

States: queued -> running -> done | failed | cancelled; a cancel of a running job goes through
`cancelling`. A job found `running` when the service starts was interrupted: it is queued again and
resumes from its `episodes.jsonl`.
"""

from __future__ import annotations

import json
import sqlite3
import time
import uuid
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

QUEUED, RUNNING, CANCELLING, DONE, FAILED, CANCELLED = (
    "queued",
    "running",
    "cancelling",
    "done",
    "failed",
    "cancelled",
)
FINAL_STATES = (DONE, FAILED, CANCELLED)
DB_FILE = "jobs.sqlite"
#: a run's id: the first hex digits of a random UUID
RUN_ID_DIGITS = 12
RUN_ID_PATTERN = f"^[0-9a-f]{{{RUN_ID_DIGITS}}}$"

_SCHEMA = """
CREATE TABLE IF NOT EXISTS jobs (
    id TEXT PRIMARY KEY,
    spec TEXT NOT NULL,
    state TEXT NOT NULL,
    created_s REAL NOT NULL,
    started_s REAL,
    finished_s REAL,
    planned INTEGER,
    done INTEGER NOT NULL DEFAULT 0,
    total INTEGER NOT NULL DEFAULT 0,
    successes INTEGER NOT NULL DEFAULT 0,
    evaluated INTEGER NOT NULL DEFAULT 0,
    errors INTEGER NOT NULL DEFAULT 0,
    elapsed_s REAL NOT NULL DEFAULT 0,
    error TEXT
)
"""


@dataclass(frozen=True)
class Job:
    id: str
    spec: dict
    state: str
    created_s: float
    started_s: float | None
    finished_s: float | None
    planned: int | None  # episodes of the whole run (all variants), known once the job starts
    done: int  # finished by the current attempt
    total: int  # to run in the current attempt (the rest were finished before a restart)
    successes: int
    evaluated: int  # finished without error in the current attempt
    errors: int
    elapsed_s: float
    error: str | None

    @property
    def eta_s(self) -> float | None:
        if self.state != RUNNING or self.done == 0 or self.total == 0:
            return None
        return self.elapsed_s / self.done * (self.total - self.done)

    @property
    def running_success_rate(self) -> float | None:
        return self.successes / self.evaluated if self.evaluated else None


class JobStore:
    def __init__(self, runs_dir: Path):
        runs_dir.mkdir(parents=True, exist_ok=True)
        self.path = runs_dir / DB_FILE
        with self._connect() as db:
            db.execute("PRAGMA journal_mode=WAL")
            db.execute(_SCHEMA)

    @contextmanager
    def _connect(self):
        db = sqlite3.connect(self.path, timeout=30, isolation_level=None)
        db.row_factory = sqlite3.Row
        try:
            yield db
        finally:
            db.close()

    def create(self, spec: dict) -> Job:
        """Store a queued job. The spec is stored as UTF-8 text, so one that could not be answered (a lone
        surrogate) is refused here, before a row exists, with a UnicodeEncodeError."""
        job_id = uuid.uuid4().hex[:RUN_ID_DIGITS]
        text = json.dumps(spec, sort_keys=True, ensure_ascii=False)
        text.encode("utf-8")
        with self._connect() as db:
            db.execute(
                "INSERT INTO jobs (id, spec, state, created_s) VALUES (?, ?, ?, ?)",
                (job_id, text, QUEUED, time.time()),
            )
        return self.get(job_id)

    def get(self, job_id: str) -> Job | None:
        with self._connect() as db:
            row = db.execute("SELECT * FROM jobs WHERE id = ?", (job_id,)).fetchone()
        return _job(row) if row else None

    def list(self, offset: int = 0, limit: int = 100) -> list[Job]:
        with self._connect() as db:
            rows = db.execute(
                "SELECT * FROM jobs ORDER BY created_s, id LIMIT ? OFFSET ?", (limit, offset)
            ).fetchall()
        return [_job(r) for r in rows]

    def by_state(self, *states: str) -> list[Job]:
        marks = ",".join("?" * len(states))
        with self._connect() as db:
            rows = db.execute(
                f"SELECT * FROM jobs WHERE state IN ({marks}) ORDER BY created_s, id", states
            ).fetchall()
        return [_job(r) for r in rows]

    def claim(self, job_id: str) -> bool:
        """queued -> running, atomically (False if someone cancelled it meanwhile)."""
        with self._connect() as db:
            cur = db.execute(
                "UPDATE jobs SET state = ?, started_s = COALESCE(started_s, ?), done = 0, total = 0, "
                "successes = 0, evaluated = 0, errors = 0, elapsed_s = 0 WHERE id = ? AND state = ?",
                (RUNNING, time.time(), job_id, QUEUED),
            )
        return cur.rowcount == 1

    def progress(self, job_id: str, **fields) -> None:
        sets = ", ".join(f"{k} = ?" for k in fields)
        with self._connect() as db:
            db.execute(f"UPDATE jobs SET {sets} WHERE id = ?", (*fields.values(), job_id))

    def request_cancel(self, job_id: str) -> Job | None:
        """A queued job is cancelled at once; a running one is asked to stop after its episodes in flight."""
        with self._connect() as db:
            db.execute(
                "UPDATE jobs SET state = ?, finished_s = ? WHERE id = ? AND state = ?",
                (CANCELLED, time.time(), job_id, QUEUED),
            )
            db.execute("UPDATE jobs SET state = ? WHERE id = ? AND state = ?", (CANCELLING, job_id, RUNNING))
        return self.get(job_id)

    def delete(self, job_id: str) -> bool:
        """Forget a finished job (done, failed or cancelled); False if it is not finished (or not there)."""
        marks = ",".join("?" * len(FINAL_STATES))
        with self._connect() as db:
            cur = db.execute(f"DELETE FROM jobs WHERE id = ? AND state IN ({marks})", (job_id, *FINAL_STATES))
        return cur.rowcount == 1

    def finish(self, job_id: str, state: str, error: str | None = None) -> None:
        with self._connect() as db:
            db.execute(
                "UPDATE jobs SET state = ?, finished_s = ?, error = ? WHERE id = ?",
                (state, time.time(), error, job_id),
            )

    def requeue_interrupted(self) -> list[str]:
        """At start-up: jobs left running by a stopped service go back to the queue (cancelling ones end)."""
        with self._connect() as db:
            ids = [r["id"] for r in db.execute("SELECT id FROM jobs WHERE state = ?", (RUNNING,))]
            db.execute("UPDATE jobs SET state = ? WHERE state = ?", (QUEUED, RUNNING))
            db.execute(
                "UPDATE jobs SET state = ?, finished_s = ? WHERE state = ?",
                (CANCELLED, time.time(), CANCELLING),
            )
        return ids


def _job(row: sqlite3.Row) -> Job:
    body = dict(row)
    body["spec"] = json.loads(body["spec"])
    return Job(**body)
