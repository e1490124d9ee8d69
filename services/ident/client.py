"""Client of the identification service."""

from __future__ import annotations

import time
from typing import Any

import numpy as np
import zenoh

from services.bus import frames, keys, rpc
from services.bus.messages import ErrorReply
from services.bus.rpc import RemoteError
from services.jobs import TERMINAL
from services.ident.messages import DatasetImport, IdRef, JobRequest
from services.job_service import JobRef



class IdentClient:
    def __init__(self, session: zenoh.Session, service_id: str = "ident1", *, timeout_s: float = 30.0) -> None:
        self.session = session
        self.service_id = keys.check_id(service_id)
        self.timeout_s = timeout_s

    def _call(self, topic: str, request: Any = None, **kwargs: Any) -> Any:
        return rpc.call(self.session, keys.service("ident", self.service_id, topic), request,
                        timeout_s=self.timeout_s, **kwargs)

    def put_dataset(self, u: np.ndarray, y: np.ndarray, fs: float, name: str = "", meta: dict | None = None) -> dict:
        payload = frames.encode({"u": np.asarray(u, float), "y": np.asarray(y, float)},
                                header={"fs": fs, "name": name, "meta": meta or {}})
        return self._call("datasets/put", payload=payload)

    def import_file(self, data: bytes, filename: str, fs: float | None = None, name: str = "", axis: str = "x") -> dict:
        attachment = DatasetImport(filename=filename, fs=fs, name=name, axis=axis).model_dump_json().encode()
        return self._call("datasets/import", payload=data, attachment=attachment)

    def datasets(self) -> list[dict]:
        return self._call("datasets/list")["data"]

    def submit(self, request: JobRequest | dict) -> dict:
        request = request if isinstance(request, JobRequest) else JobRequest.model_validate(request)
        return self._call("jobs/submit", request)

    def status(self, job: str) -> dict:
        return self._call("jobs/status", JobRef(job=job))

    def cancel(self, job: str) -> dict:
        return self._call("jobs/cancel", JobRef(job=job))

    def wait(self, job: str, timeout_s: float = 600.0, poll_s: float = 0.1) -> dict:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            status = self.status(job)
            if status["status"] in TERMINAL:
                return status
            time.sleep(poll_s)
        raise TimeoutError(f"job {job} still {status['status']} after {timeout_s} s")

    def model(self, model_id: str) -> dict:
        return self._call("models/get", IdRef(id=model_id))

    def model_of(self, model_or_job: str) -> dict:
        """The model record named by a model id or by the id of the job that made it (the REST model id)."""
        try:
            return self.model(model_or_job)
        except RemoteError as error:
            if error.code != "not_found":
                raise
        status = self.status(model_or_job)  # not_found again names the job
        model_id = (status.get("result") or {}).get("model_id")
        if status["status"] != "succeeded" or not model_id:
            raise RemoteError(ErrorReply(code="invalid", message=f"model {model_or_job!r} is {status['status']}, not ready",
                                         field="model"))
        return self.model(model_id)

    def models(self) -> list[dict]:
        return self._call("models/list")["data"]
