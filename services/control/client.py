"""Client of the control service."""

from __future__ import annotations

import time
from typing import Any

import zenoh

from services.bus import frames, keys, rpc
from services.control.messages import TrackingRequest
from services.job_service import JobRef
from services.jobs import TERMINAL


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

    def record(self, job: str) -> frames.Frame:
        """A finished run's stored record (every column) as one frame."""
        return frames.decode(self._call("runs/record", JobRef(job=job), raw=True))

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
