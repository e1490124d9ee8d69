"""After a backend restart: the logs of tracking runs it was writing, completed from the control service.

A backend that dies mid-run leaves a torn MCAP (everything flushed up to about a second
before) and the run marked ``interrupted`` at the next start-up. Its control job would go
on with nobody watching (a stage moves hardware; the next run would queue behind it: 41 s
for a 100,000-sample remote run), so the restarted backend stops it first
(:func:`stop_orphaned_jobs`, before it serves a request): cancelled at the control service
and aborted on the stage, which keeps what was recorded. For each such run whose control
job is known (the executor stores it in the run's result as soon as the job is accepted),
a thread waits for the job to end, then writes the log anew: the run's metadata and events as they were recovered,
every sample of the stored record, an event ``log_completed``; the new file replaces the
torn one atomically. The run stays ``interrupted`` (it was), with its sample count true.
"""

from __future__ import annotations

import logging
import threading
import time
from pathlib import Path
from typing import Any

import zenoh

from backend.config import BackendSettings
from backend.runs.log_rewrite import rewrite_in_own_process
from backend.runs.store import RunStore
from services.bus import keys
from services.control.client import ControlClient
from services.jobs import TERMINAL
from services.stage.client import StageClient

log = logging.getLogger("piezolab.backend")
MEET_CONTROL_S = 3.0
JOB_WAIT_S = 900.0  # a job that could not be stopped at the restart plays to its end first


def _interrupted_tracking_runs(store: RunStore) -> list[dict[str, Any]]:
    """The tracking runs marked ``interrupted`` at this start-up whose control job is known."""
    return [run for run in map(store.run, store.interrupted)
            if run is not None and run["kind"] == "tracking" and (run.get("result") or {}).get("control_job")]


def stop_orphaned_jobs(session: zenoh.Session, settings: BackendSettings, store: RunStore) -> list[str]:
    """Cancel and abort the control jobs of runs this backend marked interrupted that still run (their ids)."""
    stopped = []
    runs = _interrupted_tracking_runs(store)
    if runs:  # a session just opened meets its peers a moment later: wait (briefly) for the control service
        alive = keys.service("control", settings.control_id, "alive")
        deadline = time.monotonic() + MEET_CONTROL_S
        while not any(reply.ok is not None for reply in session.liveliness().get(alive, timeout=0.5)):
            if time.monotonic() > deadline:
                break
            time.sleep(0.05)
    for run in runs:
        run_id, job = run["id"], run["result"]["control_job"]
        control = ControlClient(session, settings.control_id, timeout_s=2.0)
        try:
            if control.status(job)["status"] in TERMINAL:
                continue
            control.cancel(job)
            StageClient(session, run["stage"], timeout_s=2.0).abort()  # its loop: nothing else runs on the stage
            stopped.append(job)
            log.info("run %s: its control job %s was still running after the restart; stopped", run_id, job)
        except Exception as error:  # the control service or the stage is restarting too: it stops it then
            log.warning("run %s: could not stop control job %s (%s)", run_id, job, error)
    return stopped


def complete_interrupted_logs(session: zenoh.Session, settings: BackendSettings, store: RunStore) -> list[threading.Thread]:
    """Start one thread per interrupted tracking run with a known control job (returns them)."""
    threads = []
    for run in _interrupted_tracking_runs(store):
        job = run["result"]["control_job"]
        if not run.get("log"):
            continue
        thread = threading.Thread(target=_complete, args=(session, settings, store, run, job),
                                  name=f"recover-{run['id']}", daemon=True)
        thread.start()
        threads.append(thread)
    return threads


def _complete(session: zenoh.Session, settings: BackendSettings, store: RunStore, run: dict[str, Any], job: str) -> None:
    control = ControlClient(session, settings.control_id, timeout_s=5.0)
    deadline = time.monotonic() + JOB_WAIT_S
    try:
        while True:
            try:
                status = control.status(job)
                if status["status"] in TERMINAL:
                    break
            except Exception:  # the control service is (re)starting
                pass
            if time.monotonic() > deadline:
                return
            time.sleep(0.5)
        record = ControlClient(session, settings.control_id).record(job)
        rewrite_in_own_process(Path(settings.data_dir) / run["log"], run, record.columns)
        store.update_run(run["id"], samples=record.n_samples,
                         message=f"log completed from the control service's record ({record.n_samples} samples)")
    except Exception:
        log.exception("run %s: the log could not be completed from job %s", run["id"], job)
