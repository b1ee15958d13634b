"""Starts queued jobs, at most `max_running_jobs` at a time, each in a spawned process running
`worker.run_job`; notices processes that died and fails their jobs."""

from __future__ import annotations

import multiprocessing
import os
import threading

from navsim.service import jobs
from navsim.service.config import ServiceConfig
from navsim.service.worker import run_job


class Scheduler:
    def __init__(self, config: ServiceConfig, store: jobs.JobStore):
        self.config = config
        self.store = store
        self._context = multiprocessing.get_context("spawn")
        self._processes: dict[str, multiprocessing.process.BaseProcess] = {}
        self._stop = threading.Event()
        self._shutdown = self._context.Event()
        self._thread = threading.Thread(target=self._loop, name="navsim-scheduler", daemon=True)

    def start(self) -> None:
        self.store.requeue_interrupted()
        self._thread.start()

    def stop(self) -> None:
        """Stop scheduling; running jobs see their parent gone after their episodes in flight and exit,
        leaving their jobs `running`, so the next start resumes them."""
        self._stop.set()
        self._thread.join(timeout=5)
        self._shutdown.set()
        for process in self._processes.values():
            process.join()
        del self._shutdown  # its semaphores are freed now, not left to the resource tracker's warning

    def _loop(self) -> None:
        while not self._stop.is_set():
            self.tick()
            self._stop.wait(self.config.poll_interval_s)

    def tick(self) -> None:
        for job_id, process in list(self._processes.items()):
            if process.is_alive():
                continue
            process.join()
            del self._processes[job_id]
            job = self.store.get(job_id)
            if job is not None and job.state in (jobs.RUNNING, jobs.CANCELLING):
                self.store.finish(job_id, jobs.FAILED, f"job process exited with code {process.exitcode}")
        for job in self.store.by_state(jobs.QUEUED):
            if len(self._processes) >= self.config.max_running_jobs:
                return
            if not self.store.claim(job.id):
                continue
            process = self._context.Process(
                target=run_job,
                args=(self.config, job.id, os.getpid(), self._shutdown),
                name=f"navsim-job-{job.id}",
            )
            process.start()
            self._processes[job.id] = process
