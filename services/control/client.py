"""Client of the control service."""

from __future__ import annotations

import time
from typing import Any

import numpy as np
import zenoh

from services.bus import frames, keys, rpc
from services.control.messages import RecordRequest, TrackingRequest
from services.job_service import JobRef
from services.jobs import TERMINAL

RECORD_ROWS = 100_000  # rows per runs/record reply: 6.4 MB for a one-axis tracking record's 8 columns


class ControlClient:
    def __init__(self, session: zenoh.Session, service_id: str = "control1", *, timeout_s: float = 30.0) -> None:
        self.session = session
        self.service_id = keys.check_id(service_id)
        self.timeout_s = timeout_s

    def _call(self, topic: str, request: Any = None, raw: bool = False) -> Any:
        return rpc.call(self.session, keys.service("control", self.service_id, topic), request, timeout_s=self.timeout_s,
                        raw=raw)

    def submit(self, request: TrackingRequest | dict) -> dict:
        request = request if isinstance(request, TrackingRequest) else TrackingRequest.model_validate(request)
        return self._call("runs/submit", request)

    def status(self, job: str) -> dict:
        return self._call("runs/status", JobRef(job=job))

    def cancel(self, job: str) -> dict:
        return self._call("runs/cancel", JobRef(job=job))

    def record(self, job: str, rows_per_reply: int = RECORD_ROWS) -> frames.Frame:
        """A finished run's stored record (every column) as one frame, fetched ``rows_per_reply``
        rows a reply. In one reply, a 3,000,000-sample record was ~180 MB that Zenoh received in
        pieces smaller than malloc's mmap threshold: the backend's arenas kept that much free
        address space, which later requests' arrays then filled and left resident."""
        piece = self.record_rows(job, 0, rows_per_reply)
        n_samples = int(piece.header["n_samples"])
        columns = {name: np.empty(n_samples, dtype=np.float64) for name in piece.columns}
        start = 0
        while True:
            for name, values in piece.columns.items():
                columns[name][start:start + len(values)] = values
            start += piece.n_samples
            if start >= n_samples or not piece.n_samples:
                break
            piece = self.record_rows(job, start, rows_per_reply)
        return frames.Frame(columns=columns, start_index=0, header={"job": job})

    def record_rows(self, job: str, start: int = 0, rows: int | None = None) -> frames.Frame:
        """Rows ``start`` … ``start + rows - 1`` of a finished run's stored record; its header has the record's
        ``n_samples``."""
        return frames.decode(self._call("runs/record", RecordRequest(job=job, start=start, rows=rows), raw=True))

    def record_key(self, job: str = "*") -> str:
        """Where the chunks of job ``job`` (``*``: every job) are published while it runs."""
        return keys.service("control", self.service_id, f"runs/{job}/record")

    def runs(self) -> list[dict]:
        return self._call("runs/list")["data"]

    def wait(self, job: str, timeout_s: float = 600.0, poll_s: float = 0.1) -> dict:
        deadline = time.monotonic() + timeout_s
        while True:
            status = self.status(job)
            if status["status"] in TERMINAL or time.monotonic() > deadline:
                return status
            time.sleep(poll_s)
