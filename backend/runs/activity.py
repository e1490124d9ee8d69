"""What a running run can do: record samples (log + live), report progress, check for abort.

A :class:`RunActivity` is handed to an executor (identification.py, tracking.py). It owns
the run's MCAP log (``<data_dir>/runs/<id>.mcap``, runlog/mcap_log.py), written as
chunks arrive and flushed every second by the log itself, so a crash of the backend costs
at most about a second of the record.
"""

from __future__ import annotations

import logging
import threading
import time
from pathlib import Path
from typing import Any, Callable

import numpy as np
import zenoh

from backend.config import BackendSettings
from backend.runs.columns_cache import MAX_SAMPLES as COLUMNS_MAX_SAMPLES
from backend.runs.columns_cache import ColumnCollector
from backend.runs.events import EventHub, LiveDecimator
from backend.runs.store import RunStore
from runlog.mcap_log import PER_SAMPLE_LIMIT, RunLog

log = logging.getLogger(__name__)
STATE_INTERVAL_S = 1.0


class RunEnded(Exception):
    """A run that ended without success but keeps a result (its partial metrics, its summary)."""

    def __init__(self, reason: str, result: dict[str, Any] | None = None) -> None:
        super().__init__(reason)
        self.result = result or {}


class RunAborted(RunEnded):
    """Raised inside an executor once the run was asked to stop (with what it recorded, if anything)."""


class RunActivity:
    def __init__(self, run: dict[str, Any], *, session: zenoh.Session, settings: BackendSettings, store: RunStore,
                 hub: EventHub, publish_state: Callable[[], None] = lambda: None) -> None:
        self.run_id: str = run["id"]
        self.spec: dict[str, Any] = run["spec"]
        self.batch: str | None = run.get("batch")
        self.session, self.settings, self.store, self.hub = session, settings, store, hub
        self.abort_requested = threading.Event()
        self.abort_reason = "aborted by request"
        # The run needs its stage no more: the stage's next run may start (manager.py) while this
        # one completes its log. Set at the run's end, or earlier by release_stage().
        self.stage_released = threading.Event()
        # The backend is stopping: end now, leave the log's fill-in to the next start
        # (recovery.complete_interrupted_logs rewrites it from the stored record), so that a
        # restart is not held up by writing the rest of a long record.
        self.interrupting = False
        self._on_abort: list[Callable[[], None]] = []
        self._rows: dict[str, int] = {}  # per column: rows logged from 0 (what a fill-in must add)
        self.log: RunLog | None = None
        self.log_path: Path | None = None
        self._live: LiveDecimator | None = None
        self._columns = ColumnCollector()  # saved beside the log for the console's plots (columns_cache.py)
        self._last_progress_store = 0.0
        self._publish_state = publish_state  # the run's public state to the watchers (samples so far, …)
        self._last_state = time.monotonic()

    # -- abort --------------------------------------------------------------------------
    def request_abort(self, reason: str = "aborted by request") -> None:
        if not self.abort_requested.is_set():
            self.abort_reason = reason
        self.abort_requested.set()
        for stop in list(self._on_abort):
            try:
                stop()
            except Exception:  # the stage or service may be gone; the run ends aborted anyway
                pass

    def on_abort(self, stop: Callable[[], None]) -> None:
        """Call ``stop`` when an abort is requested (also right away if one already was)."""
        self._on_abort.append(stop)
        if self.abort_requested.is_set():
            stop()

    def release_stage(self, reason: str | None = None) -> None:
        """Free the stage's lane before the run's end: all the run has left to do is write rows it already holds.

        After its controller died, a run fills its log from the stage's kept record (a
        simulated stage records far ahead of the relay: up to several seconds of writing).
        The run's end is still announced only when its log is whole; the stage, which is
        safe and free, takes its next run meanwhile (issue 12: a new run within 2 s of a fault).
        An abort of this run from now on ends only its own writing: its stops (the stage's
        abort among them) would now stop the stage's next run. With ``reason`` (why the run
        is ending) the run's message says it at once, before its end is announced.
        """
        self._on_abort.clear()
        if reason:
            self.say(f"{reason}; completing its log from the stage's record")
        self.stage_released.set()

    def say(self, message: str) -> None:
        """Set the run's message now (the store, then its watchers)."""
        self.store.update_run(self.run_id, message=message)
        self._publish_state()

    def check_abort(self) -> None:
        if self.abort_requested.is_set():
            raise RunAborted("aborted by request")

    # -- log and live samples -------------------------------------------------------------
    def open_log(self, fs: float, expected_samples: int) -> RunLog:
        runs_dir = Path(self.settings.data_dir) / "runs"
        runs_dir.mkdir(parents=True, exist_ok=True)
        self.log_path = runs_dir / f"{self.run_id}.mcap"
        self.log = RunLog(self.log_path, run_id=self.run_id, spec=self.spec, fs=fs,
                          per_sample=expected_samples <= PER_SAMPLE_LIMIT)
        self._live = LiveDecimator(self.run_id, fs)
        if expected_samples > COLUMNS_MAX_SAMPLES:
            # It will not fit: collecting up to the limit only to drop it would hold that much
            # memory for nothing (its page reads the log, as for any run without the file).
            self._columns.overflowed = True
        self.store.update_run(self.run_id, log=str(self.log_path.relative_to(Path(self.settings.data_dir))))
        self.log.write_event("running")
        return self.log

    def record(self, columns: dict[str, np.ndarray], start: int) -> None:
        """A recorded chunk: into the log, and decimated to the live watchers."""
        if not columns:
            return
        self.log.write_columns(columns, start)
        self._columns.add(columns, start)
        n = len(next(iter(columns.values())))
        for name in columns:
            if self._rows.get(name, 0) >= start:  # contiguous from 0: the fill-in adds what follows
                self._rows[name] = max(self._rows.get(name, 0), start + n)
        self.store.update_run(self.run_id, samples=self.log.samples_written)
        event = self._live.event(columns, start)
        if event is not None:
            self.hub.publish(event)
        now = time.monotonic()
        if now - self._last_state >= STATE_INTERVAL_S:  # watchers see the sample count grow, once a second
            self._last_state = now
            self._publish_state()

    def write_prediction(self, axis: str, method: str, values: np.ndarray, start: int) -> None:
        """A model's free run on the validation record: into the log (``/<axis>/prediction/<method>``) and
        into the columns saved beside it, which ``/data`` reads (so the report's Fig. 7 finds it)."""
        self.log.write_prediction(axis, method, values, start_index=start)
        self._columns.add({f"{axis}.prediction/{method}": values}, start)

    def missing_rows(self, lengths: dict[str, int]) -> dict[int, list[str]]:
        """Columns of a record of ``lengths`` that the log lacks rows of, grouped by the first missing row."""
        missing: dict[int, list[str]] = {}
        for name, length in lengths.items():
            have = self._rows.get(name, 0)
            if have < length:
                missing.setdefault(have, []).append(name)
        return missing

    def progress(self, fraction: float, message: str) -> None:
        fraction = float(min(1.0, max(0.0, fraction)))
        now = time.monotonic()
        # The store is the record; progress is for watchers: write it at most 10 times a second.
        if now - self._last_progress_store > 0.1 or fraction >= 1.0:
            self.store.update_run(self.run_id, progress=fraction, message=message)
            self._last_progress_store = now
        self.hub.publish({"type": "progress", "run_id": self.run_id, "progress": fraction, "message": message})
        if self.log is not None:
            self.log.write_progress(fraction, 1.0)

    def waiting(self, message: str) -> None:
        """While the run waits for a service to come on the bus: abortable, and saying what it waits for."""
        self.check_abort()
        self.progress(0.0, message)

    def event(self, state: str, reason: str = "") -> None:
        if self.log is not None:
            self.log.write_event(state, reason)

    def close_log(self, state: str, reason: str | None) -> None:
        if self.log is None:
            return
        try:
            self.log.write_event(state, reason)
        finally:
            self.log.close()
        try:
            self._columns.save(self.log_path, self.log.fs, self.log.samples_written)
        except OSError:
            log.exception("run %s: the columns beside its log were not saved (the log is read instead)", self.run_id)
