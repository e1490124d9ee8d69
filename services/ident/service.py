"""``piezolab ident``: datasets and identification jobs on the bus.

Keys (``piezolab/ident/<id>/…``): ``datasets/put`` (a frame with ``u``, ``y`` columns and
``{"name", "fs"}`` in its header), ``datasets/import`` (file bytes + a JSON attachment
:class:`DatasetImport`), ``datasets/list``, ``datasets/get``, ``jobs/submit``,
``jobs/status``, ``jobs/list``, ``jobs/cancel``, ``models/list``, ``models/get``;
``jobs/events`` is published on every job change; liveliness ``alive``.
"""

from __future__ import annotations

from pathlib import Path

import zenoh
from pydantic import ValidationError

from piezolab.datasets import DatasetError, make_dataset
from services.bus import frames, rpc
from services.ident.datasets import load_file
from services.job_service import JobService
from services.jobs import Job
from services.ident.messages import DatasetImport, IdRef, JobRequest
from services.ident.store import IdentStore
from services.ident.worker import run_job

ROLE = "ident"


class IdentService(JobService):
    role = ROLE

    def __init__(self, session: zenoh.Session, service_id: str, data_dir: Path) -> None:
        self.store = IdentStore(Path(data_dir) / "ident" / service_id)
        super().__init__(session, service_id)
        self.serve({
            "datasets/put": self._on_dataset_put, "datasets/import": self._on_dataset_import,
            "datasets/list": lambda q: {"data": self.store.datasets()},
            "datasets/get": self._on_dataset_get,
            "jobs/submit": self._on_submit,
            "models/list": lambda q: {"data": self.store.models()},
            "models/get": self._on_model_get,
        })

    def run_job(self, job: Job, progress) -> dict:
        return run_job(self.store, job.spec, progress)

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
        refs = [request.datasets.degenerate, request.datasets.sweep, request.datasets.heldout, request.validation,
                 *request.datasets.extra]
        fields = ["datasets.degenerate", "datasets.sweep", "datasets.heldout", "validation",
                  *(f"datasets.extra.{i}" for i in range(len(request.datasets.extra)))]
        for field, ref in zip(fields, refs):
            if ref is not None:
                try:
                    self.store.dataset_info(ref)
                except KeyError as error:
                    raise rpc.RequestError("not_found", f"{field}: {error.args[0]}", field=field) from None
        job = self.queue.submit(request.model_dump())
        return job.public()

    def _on_model_get(self, query: zenoh.Query) -> dict:
        request = rpc.parse(query, IdRef)
        try:
            return self.store.model(request.id)
        except KeyError as error:
            raise rpc.RequestError("not_found", error.args[0], field="id") from None
