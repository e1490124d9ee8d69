"""``piezolab ident``: datasets and identification jobs on the bus.

Keys (``piezolab/ident/<id>/…``): ``datasets/put`` (a frame with ``u``, ``y`` columns and
``{"name", "fs"}`` in its header), ``datasets/import`` (file bytes + a JSON attachment
:class:`DatasetImport`), ``datasets/list``, ``datasets/get``, ``jobs/submit``,
``jobs/status``, ``jobs/list``, ``jobs/cancel``, ``models/list``, ``models/get``;
``jobs/events`` is published on every job change; liveliness ``alive``.
"""

from __future__ import annotations

import json
from pathlib import Path

import zenoh
from pydantic import ValidationError

from piezolab.datasets import DatasetError, make_dataset
from services.bus import frames, keys, rpc
from services.ident.datasets import load_file
from services.jobs import Job, JobQueue
from services.ident.messages import DatasetImport, IdRef, JobRef, JobRequest
from services.ident.store import IdentStore
from services.ident.worker import run_job

ROLE = "ident"


class IdentService:
    def __init__(self, session: zenoh.Session, service_id: str, data_dir: Path) -> None:
        self.session = session
        self.service_id = keys.check_id(service_id)
        self.store = IdentStore(Path(data_dir) / "ident" / service_id)
        self._events = session.declare_publisher(self._key("jobs/events"))
        self.queue = JobQueue(lambda job, progress: run_job(self.store, job.spec, progress), on_change=self._publish)
        handlers = {
            "datasets/put": self._on_dataset_put, "datasets/import": self._on_dataset_import,
            "datasets/list": lambda q: {"data": self.store.datasets()},
            "datasets/get": self._on_dataset_get,
            "jobs/submit": self._on_submit, "jobs/status": self._on_status,
            "jobs/list": lambda q: {"data": [job.public() for job in self.queue.jobs()]},
            "jobs/cancel": self._on_cancel,
            "models/list": lambda q: {"data": self.store.models()},
            "models/get": self._on_model_get,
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

    # -- datasets -----------------------------------------------------------------------
    def _on_dataset_put(self, query: zenoh.Query) -> dict:
        try:
            frame = frames.decode(query.payload.to_bytes())
            dataset = make_dataset(frame.columns.get("u"), frame.columns.get("y"), frame.header.get("fs", float("nan")),
                                   name=str(frame.header.get("name", "")), source=str(frame.header.get("source", "frames")),
                                   meta=frame.header.get("meta") or {})
        except frames.FrameError as error:
            raise rpc.RequestError("invalid", f"payload: {error}", field="payload") from None
        except DatasetError as error:
            raise rpc.RequestError("invalid", str(error), field=error.field) from None
        return self.store.add_dataset(dataset)

    def _on_dataset_import(self, query: zenoh.Query) -> dict:
        if query.attachment is None:
            raise rpc.RequestError("invalid", "attachment: a JSON object with filename (and fs for CSV) is required",
                                   field="attachment")
        try:
            request = DatasetImport.model_validate_json(query.attachment.to_bytes())
        except ValidationError as error:
            raise rpc.invalid(error) from None
        try:
            dataset = load_file(query.payload.to_bytes() if query.payload else b"", filename=request.filename,
                                fs=request.fs, name=request.name, axis=request.axis)
        except DatasetError as error:
            raise rpc.RequestError("invalid", str(error), field=error.field) from None
        return self.store.add_dataset(dataset)

    def _on_dataset_get(self, query: zenoh.Query) -> dict:
        request = rpc.parse(query, IdRef)
        try:
            return self.store.dataset_info(request.id)
        except KeyError as error:
            raise rpc.RequestError("not_found", error.args[0], field="id") from None

    # -- jobs ---------------------------------------------------------------------------
    def _on_submit(self, query: zenoh.Query) -> dict:
        request = rpc.parse(query, JobRequest)
        refs = [request.datasets.degenerate, request.datasets.sweep, request.datasets.heldout, request.validation]
        for field, ref in zip(("datasets.degenerate", "datasets.sweep", "datasets.heldout", "validation"), refs):
            if ref is not None:
                try:
                    self.store.dataset_info(ref)
                except KeyError as error:
                    raise rpc.RequestError("not_found", f"{field}: {error.args[0]}", field=field) from None
        job = self.queue.submit(request.model_dump())
        return job.public()

    def _job(self, query: zenoh.Query) -> Job:
        request = rpc.parse(query, JobRef)
        try:
            return self.queue.get(request.job)
        except KeyError as error:
            raise rpc.RequestError("not_found", error.args[0], field="job") from None

    def _on_status(self, query: zenoh.Query) -> dict:
        return self._job(query).public()

    def _on_cancel(self, query: zenoh.Query) -> dict:
        return self.queue.cancel(self._job(query).id).public()

    def _on_model_get(self, query: zenoh.Query) -> dict:
        request = rpc.parse(query, IdRef)
        try:
            return self.store.model(request.id)
        except KeyError as error:
            raise rpc.RequestError("not_found", error.args[0], field="id") from None
