"""One job, in a process of its own: the service's API stays responsive, and a job that crashes takes
only itself down. A lock on the run folder makes sure that two processes never write the same run (an
orphan of a killed service finishes its episode in flight before the resumed job starts)."""

from __future__ import annotations

import os
import time
import traceback

from navsim.run.results import run_lock
from navsim.service import jobs
from navsim.service.config import ServiceConfig
from navsim.service.spec import RunRequest, SpecRejected
from scenes.errors import InputError
from vla_bridge.errors import NavigatorError

#: how often the job looks at the database for a cancel request
_STOP_POLL_S = 0.5


def run_job(config: ServiceConfig, job_id: str, parent_pid: int, shutdown) -> None:
    """`shutdown` (an Event) is set when the service stops: the job ends after its episodes in flight and
    stays `running`, so the next start resumes it; so it does when the service is killed (`parent_pid`)."""
    from navsim.run.backends import start_workers_early
    from navsim.run.sources import load_episodes
    from navsim.service.spec import to_eval_spec

    store = jobs.JobStore(config.runs_dir)
    job = store.get(job_id)
    run_dir = config.runs_dir / job_id
    run_dir.mkdir(parents=True, exist_ok=True)
    with run_lock(run_dir, wait=True):
        orphaned = lambda: shutdown.is_set() or os.getppid() != parent_pid  # noqa: E731
        try:
            spec = to_eval_spec(RunRequest(**job.spec), config, run_dir)
            start_workers_early(spec)  # the fork server's imports overlap the runner's and the report's
            from navsim.report.tables import write_report
            from navsim.run.runner import run_eval

            selected = spec.episode_ids or load_episodes(spec.dataset)[: spec.episodes]
            store.progress(job_id, planned=len(selected) * len(spec.variants))
            last = {"t": 0.0, "stop": False}

            def should_stop() -> bool:
                now = time.monotonic()
                if now - last["t"] >= _STOP_POLL_S:
                    last["t"] = now
                    last["stop"] = orphaned() or store.get(job_id).state == jobs.CANCELLING
                return last["stop"]

            counts = {"ok": 0, "error": 0}

            def progress(p) -> None:
                counts[p.status] = counts.get(p.status, 0) + 1
                store.progress(
                    job_id,
                    done=p.done,
                    total=p.total,
                    elapsed_s=p.elapsed_s,
                    errors=counts["error"],
                    evaluated=counts["ok"],
                    successes=round(p.success_rate * counts["ok"]) if counts["ok"] else 0,
                )

            summary = run_eval(spec, progress=progress, should_stop=should_stop)
            if orphaned():
                return  # the restarted service resumes this run
            if summary.stopped:
                store.finish(job_id, jobs.CANCELLED)
                return
            write_report([run_dir])
            store.finish(job_id, jobs.DONE)
        except Exception as exc:  # noqa: BLE001 - the job fails, the service goes on
            if not orphaned():
                store.finish(job_id, jobs.FAILED, failure_text(exc))


def failure_text(exc: Exception) -> str:
    """A job's error: one line for input a user can fix (a file, a record, an option the run's checks
    refused), a navigator that failed while the run prepared it, and a run whose every episode failed
    (its first error); the exception with its last frames for anything else (a bug to report)."""
    from navsim.run.runner import RunFailedError

    if isinstance(exc, (InputError, SpecRejected, RunFailedError, NavigatorError)):
        return " ".join(str(exc).split())
    lines = traceback.format_exception(exc)
    return f"{type(exc).__name__}: {exc}\n" + "".join(lines[-6:])
