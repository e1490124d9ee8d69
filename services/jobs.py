"""A FIFO of jobs (identifications, tracking runs) with progress and cancel, one worker thread per lane.

Identification jobs are CPU-bound and the machine has two cores: one lane, one job at a
time, keeps a job's wall time predictable. Tracking jobs hold a stage: one lane per stage.
"""

from __future__ import annotations

import logging
import secrets
import threading
import time
import traceback
from collections import deque
from dataclasses import dataclass, field
from typing import Any, Callable

log = logging.getLogger(__name__)

TERMINAL = ("succeeded", "failed", "cancelled")
JobFunction = Callable[["Job", Callable[[float, str], None]], dict[str, Any]]


class Cancelled(Exception):
    """Raised inside a job's progress callback once the job was cancelled."""


class JobFailed(Exception):
    """A job that failed but has a result to keep (e.g. a tracking run whose stage faulted: its record)."""

    def __init__(self, message: str, result: dict[str, Any]) -> None:
        super().__init__(message)
        self.result = result


@dataclass
class Job:
    id: str
    spec: dict[str, Any]
    status: str = "queued"  # queued → running → succeeded | failed | cancelled
    progress: float = 0.0
    message: str = ""
    error: str | None = None
    result: dict[str, Any] | None = None
    submitted: float = field(default_factory=time.time)
    started: float | None = None
    finished: float | None = None
    cancel: threading.Event = field(default_factory=threading.Event, repr=False)

    def public(self) -> dict[str, Any]:
        return {"job": self.id, "status": self.status, "progress": self.progress, "message": self.message,
                "error": self.error, "result": self.result, "submitted": self.submitted,
                "started": self.started, "finished": self.finished}


class JobQueue:
    """Jobs in FIFO order, one at a time per *lane*; lanes run in parallel.

    ``lane(spec)`` names a job's lane: the ident service has one (its fits share two
    cores), the control service one per stage (a stage is exclusive; two stages are not).
    """

    def __init__(self, run: JobFunction, on_change: Callable[[Job], None] = lambda job: None,
                 lane: Callable[[dict[str, Any]], str] = lambda spec: "") -> None:
        self._run = run
        self._on_change = on_change
        self._lane = lane
        self._jobs: dict[str, Job] = {}
        self._queues: dict[str, deque[Job]] = {}
        self._workers: dict[str, threading.Thread] = {}
        self._wake = threading.Condition()
        self._stopping = False

    def submit(self, spec: dict[str, Any]) -> Job:
        job = Job("job-" + secrets.token_hex(6), spec)
        lane = str(self._lane(spec))
        with self._wake:
            self._jobs[job.id] = job
            self._queues.setdefault(lane, deque()).append(job)
            if lane not in self._workers:
                self._workers[lane] = threading.Thread(target=self._work, args=(lane,), name=f"jobs {lane}".strip(),
                                                       daemon=True)
                self._workers[lane].start()
            self._wake.notify_all()
        self._on_change(job)
        return job

    def get(self, job_id: str) -> Job:
        if job_id not in self._jobs:
            raise KeyError(f"job {job_id!r} not found")
        return self._jobs[job_id]

    def jobs(self) -> list[Job]:
        return list(self._jobs.values())

    def cancel(self, job_id: str) -> Job:
        job = self.get(job_id)
        with self._wake:
            if job.status == "queued":
                next(queue for queue in self._queues.values() if job in queue).remove(job)
                job.status, job.finished = "cancelled", time.time()
            job.cancel.set()
        self._on_change(job)
        return job

    def stop(self) -> None:
        with self._wake:
            self._stopping = True
            for queue in self._queues.values():
                for job in queue:
                    job.cancel.set()
            self._wake.notify_all()

    def _work(self, lane: str) -> None:
        queue = self._queues[lane]
        while True:
            with self._wake:
                while not queue and not self._stopping:
                    self._wake.wait()
                if self._stopping:
                    return
                job = queue.popleft()
                job.status, job.started = "running", time.time()
            self._on_change(job)

            def progress(fraction: float, message: str, job: Job = job) -> None:
                if job.cancel.is_set():
                    raise Cancelled()
                job.progress, job.message = float(fraction), message
                self._on_change(job)

            try:
                job.result = self._run(job, progress)
                # A job cancelled while it ran and that returned (a tracking run that was
                # aborted keeps its record and partial metrics) is cancelled, with its result.
                job.status = "cancelled" if job.cancel.is_set() else "succeeded"
                job.progress = job.progress if job.cancel.is_set() else 1.0
            except Cancelled:
                job.status = "cancelled"
            except JobFailed as error:
                job.status, job.error, job.result = "failed", str(error), error.result
            except Exception as error:  # a failed fit is a failed job, not a dead service
                # The person reads the sentence; the exception's type and traceback go to the log.
                log.exception("job %s failed", job.id)
                job.status, job.error = "failed", str(error) or type(error).__name__
                job.message = traceback.format_exc(limit=3)
            job.finished = time.time()
            self._on_change(job)
