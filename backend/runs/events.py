"""Run events for live watchers: one hub, and the decimation of samples for display.

Events are plain dicts (docs/rest.md, WebSockets): ``{"type": "state", "run"}``,
``{"type": "progress", "run_id", "progress", "message"}`` and ``{"type": "samples",
"run_id", "k0", "decimation", "fs", "columns"}``. Subscribers are called from the worker
threads that run the runs; a subscriber that raises is dropped, never the run.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from typing import Any, Callable

import numpy as np

log = logging.getLogger(__name__)
Event = dict[str, Any]
Subscriber = Callable[[Event], None]

# What reaches a browser: at most this many samples per second of wall time per column
# (plus a floor per chunk, so a short fast run still draws a curve). The log keeps every sample.
LIVE_SAMPLES_PER_S = 2000
MIN_POINTS_PER_CHUNK = 100
LIVE_SIGNALS = ("command", "measured", "reference", "error")


class EventHub:
    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._subscribers: list[Subscriber] = []

    def subscribe(self, callback: Subscriber) -> Callable[[], None]:
        with self._lock:
            self._subscribers.append(callback)

        def unsubscribe() -> None:
            with self._lock:
                if callback in self._subscribers:
                    self._subscribers.remove(callback)
        return unsubscribe

    def publish(self, event: Event) -> None:
        with self._lock:
            subscribers = list(self._subscribers)
        for callback in subscribers:
            try:
                callback(event)
            except Exception:  # a broken watcher must not stop a run
                log.exception("run event subscriber failed; dropping it")
                with self._lock:
                    if callback in self._subscribers:
                        self._subscribers.remove(callback)


class LiveDecimator:
    """Turns recorded chunks into ``samples`` events within the live budget of one run."""

    def __init__(self, run_id: str, fs: float) -> None:
        self.run_id, self.fs = run_id, fs
        self._last = time.monotonic()

    def event(self, columns: dict[str, np.ndarray], start: int) -> Event | None:
        names = [name for name in columns if name.split(".", 1)[-1] in LIVE_SIGNALS]
        if not names:
            return None
        n = len(columns[names[0]])
        now = time.monotonic()
        budget = max(MIN_POINTS_PER_CHUNK, int(LIVE_SAMPLES_PER_S * (now - self._last)))
        self._last = now
        step = max(1, math.ceil(n / budget))
        out = {name: _finite_list(np.asarray(columns[name])[::step]) for name in names}
        for name in names:  # error = reference − measured, as the log has it
            axis, signal = name.split(".", 1)
            if signal == "measured" and f"{axis}.reference" in columns and f"{axis}.error" not in columns:
                error = np.asarray(columns[f"{axis}.reference"]) - np.asarray(columns[name])
                out[f"{axis}.error"] = _finite_list(error[::step])
        return {"type": "samples", "run_id": self.run_id, "k0": int(start), "decimation": step, "fs": self.fs,
                "columns": out}


def _finite_list(values: np.ndarray) -> list[float | None]:
    """JSON has no NaN: a non-finite sample is sent as null."""
    values = np.asarray(values, dtype=np.float64)
    if np.isfinite(values).all():
        return values.tolist()
    return [float(v) if math.isfinite(v) else None for v in values.tolist()]
