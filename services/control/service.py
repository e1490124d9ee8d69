"""``piezolab control``: tracking runs as queued jobs on the bus.

Keys (``piezolab/control/<id>/…``): ``runs/submit`` (:class:`TrackingRequest`),
``runs/status``, ``runs/list``, ``runs/cancel`` (``{"job"}``); ``runs/events`` is
published on every change; liveliness ``alive``. Each finished run is stored under
``<data_dir>/control/<id>/runs/<job>.npz`` (every recorded column) and ``.json``.
"""

from __future__ import annotations

import io
import json
from pathlib import Path
from typing import Any, Callable

import numpy as np
import zenoh

from services.bus import keys, rpc
from services.control.messages import JobRef, TrackingRequest
from services.control.runner import run_tracking
from services.files import atomic_write
from services.jobs import Job, JobQueue

ROLE = "control"


class ControlService:
    def __init__(self, session: zenoh.Session, service_id: str, data_dir: Path, *, ident_id: str = "ident1") -> None:
        self.session = session
        self.ident_id = ident_id
        self.service_id = keys.check_id(service_id)
        self.runs_dir = Path(data_dir) / "control" / service_id / "runs"
        self.runs_dir.mkdir(parents=True, exist_ok=True)
        self._events = session.declare_publisher(self._key("runs/events"))
        self.queue = JobQueue(self._run, on_change=self._publish)
        handlers = {
            "runs/submit": self._on_submit,
            "runs/status": lambda q: self._job(q).public(),
            "runs/list": lambda q: {"data": [job.public() for job in self.queue.jobs()]},
            "runs/cancel": lambda q: self.queue.cancel(self._job(q).id).public(),
        }
        self._served = [rpc.serve(session, self._key(topic), handler) for topic, handler in handlers.items()]
        self._token = session.liveliness().declare_token(self._key("alive"))

    def _key(self, topic: str) -> str:
        return keys.service(ROLE, self.service_id, topic)

    def close(self) -> None:
        self.queue.stop()
        self._token.undeclare()
        for queryable, _ in self._served:
            queryable.undeclare()
        self._events.undeclare()

    def _publish(self, job: Job) -> None:
        self._events.put(json.dumps({key: value for key, value in job.public().items() if key != "result"}))

    def _on_submit(self, query: zenoh.Query) -> dict:
        request = rpc.parse(query, TrackingRequest)
        return self.queue.submit(request.model_dump()).public()

    def _job(self, query: zenoh.Query) -> Job:
        request = rpc.parse(query, JobRef)
        try:
            return self.queue.get(request.job)
        except KeyError as error:
            raise rpc.RequestError("not_found", error.args[0], field="job") from None

    def _run(self, job: Job, progress: Callable[[float, str], None]) -> dict[str, Any]:
        spec, job_id = job.spec, job.id
        request = TrackingRequest.model_validate(spec)
        recording, result = run_tracking(self.session, request, progress, owner=f"control:{self.service_id}:{job_id}",
                                         default_ident=self.ident_id)
        buffer = io.BytesIO()
        np.savez(buffer, **{name.replace(".", "__"): values for name, values in recording.columns.items()})
        atomic_write(self.runs_dir / f"{job_id}.npz", buffer.getvalue())
        atomic_write(self.runs_dir / f"{job_id}.json", json.dumps({"request": spec, **result}).encode())
        return {**result, "record": str(self.runs_dir / f"{job_id}.npz")}


