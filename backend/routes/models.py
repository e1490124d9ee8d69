"""``/api/models``: identification jobs on the ident service, their models, and free-run simulation.

A model's id is the ident job's id. Job statuses map to ``queued``, ``running``, ``ready``
(succeeded) and ``failed`` (failed, or cancelled with error ``"cancelled"``); a ready model
carries its JSON and the validation metrics from the ident service's model record.
The run store remembers each job's method and, once ready, the id of the stored model, so
models stay readable after the ident service (whose jobs live in memory) restarts.
"""

from __future__ import annotations

from typing import Any, Literal

import numpy as np
from fastapi import APIRouter, Request, Response
from pydantic import BaseModel, ConfigDict, Field, model_validator

from backend.deps import SessionDep, SettingsDep
from backend.errors import ApiError, ErrorBody, FieldErrorBody, NotFound
from backend.routes.datasets import ident_call
from backend.runs.provenance import origin
from piezolab.identify.procedure import check_options, simulate_json
from piezolab.identify.registry import FAMILY_CHOICES
from services.ident.messages import DatasetId, DatasetRefs, IdRef, JobRequest, Method
from services.job_service import JobRef

router = APIRouter(prefix="/models", tags=["models"])

ModelStatus = Literal["queued", "running", "ready", "failed"]
_STATUS = {"queued": "queued", "running": "running", "succeeded": "ready", "failed": "failed", "cancelled": "failed"}


class ModelCreate(BaseModel):
    """The body of ``POST /api/models`` (the ident service's JobRequest, checked here so 422s name fields)."""

    model_config = ConfigDict(extra="forbid")

    method: Method
    datasets: DatasetRefs
    validation: DatasetId | None = Field(None, description="Dataset scored after the fit (free-run simulation).")
    options: dict[str, Any] = Field(default_factory=dict,
                                    description="Estimator settings; the sandwich's family: "
                                                f"{', '.join(FAMILY_CHOICES)}.")
    name: str = Field("", max_length=200)

    @model_validator(mode="after")
    def _options_are_the_methods(self) -> "ModelCreate":
        check_options(self.method, self.options)  # a 422 naming options.<name>, not a 500 from JobRequest
        return self


class ModelAccepted(BaseModel):
    id: str
    status: ModelStatus


class ModelRecordRef(BaseModel):
    role: str = Field(description="degenerate, sweep, extra.N, heldout or validation.")
    dataset: str


class ModelPublic(BaseModel):
    id: str
    method: str | None = Field(description="Identification method (null only if the backend lost track of it).")
    status: ModelStatus
    progress: float = 0.0
    error: str | None = None
    metrics: dict[str, Any] | None = None
    model: dict[str, Any] | None = Field(None, description="The serialised model (GET of one ready model only).")
    # Where it came from (backend/runs/provenance.py); null where it is not known (e.g. a model of CSV uploads).
    stage: str | None = Field(None, description="The stage its records were played on.")
    axis: str | None = Field(None, description="The axis of that stage.")
    plant: str | None = Field(None, description="The stage's plant, when the stage is simulated.")
    source_run: str | None = Field(None, description="The run that recorded its records.")
    family: str | None = Field(None, description="Hysteresis family of a sandwich or Hammerstein model (auto's choice).")
    records: list[ModelRecordRef] = Field(default_factory=list, description="The datasets it was fitted and scored on.")
    created: float | None = Field(None, description="When it was queued (Unix seconds).")
    name: str = ""
    procedure: dict[str, Any] | None = Field(None, description="The identification procedure's provenance "
                                             "(model.fitted_on.procedure: options, records, selection, …).")
    families: dict[str, dict[str, float | None]] | None = Field(
        None, description="Sandwich and Hammerstein: every hysteresis family fitted, with its held-out max and RMS "
                          "error and its RMS error on the identification records (µm).")
    warnings: list[str] = Field(default_factory=list, description="What the procedure noticed about its records, "
                                "e.g. a validation record that leaves the identification records' range.")


class ModelsPublic(BaseModel):
    data: list[ModelPublic]
    count: int


# A free-run simulation answers as many samples as it is given: bounded, so one request
# cannot make the backend hold gigabytes (6.7 s of samples at 30 kHz).
MAX_SIMULATE_SAMPLES = 200_000


class SimulateRequest(BaseModel):
    model_config = ConfigDict(extra="forbid")  # NaN and infinities: the route names the first such sample

    u: list[float] = Field(min_length=1, max_length=MAX_SIMULATE_SAMPLES,
                           description="Input samples (V), at the model's sample rate; finite.")


class SimulatePublic(BaseModel):
    y: list[float]


def _invalid(field: str, message: str, status_code: int = 422) -> ApiError:
    return ApiError(status_code, "validation_error", f"{field}: {message}", [FieldErrorBody(field=field, message=message)])


def _job(session, settings, job_id: str) -> dict[str, Any] | None:
    try:
        return ident_call(session, settings, "jobs/status", JobRef(job=job_id))
    except ApiError as error:
        if error.status_code == 404:
            return None
        raise


def _public(job: dict[str, Any], known: dict[str, Any] | None, record: dict[str, Any] | None = None,
            with_model: bool = False) -> ModelPublic:
    status = _STATUS.get(job["status"], "failed")
    result = job.get("result") or {}
    error = "cancelled" if job["status"] == "cancelled" else job.get("error")
    metrics = (record or {}).get("metrics") or result.get("metrics")
    method = (known or {}).get("method")
    return ModelPublic(id=job["job"], method=(record or {}).get("method", method), status=status,
                       progress=job.get("progress", 0.0), error=error if status == "failed" else None,
                       metrics=metrics if status == "ready" else None,
                       model=(record or {}).get("model") if with_model and status == "ready" else None,
                       **origin(known, record))


def _stored_public(model_id: str, known: dict[str, Any], record: dict[str, Any], with_model: bool) -> ModelPublic:
    """A model whose job the ident service no longer holds (it restarted): ready, from its stored record."""
    return ModelPublic(id=model_id, method=record.get("method", known["method"]), status="ready", progress=1.0,
                       metrics=record.get("metrics"), model=record.get("model") if with_model else None,
                       **origin(known, record))


def _record(session, settings, store, job: dict[str, Any]) -> dict[str, Any] | None:
    model_ref = (job.get("result") or {}).get("model_id")
    if job["status"] != "succeeded" or not model_ref:
        return None
    if store.model(job["job"]) is not None:
        store.set_model_ref(job["job"], model_ref)
    return ident_call(session, settings, "models/get", IdRef(id=model_ref))


def model_public(session, settings, store, model_id: str, with_model: bool = False) -> ModelPublic:
    known = store.model(model_id)
    job = _job(session, settings, model_id)
    if job is None:
        if known and known["model_ref"]:
            record = ident_call(session, settings, "models/get", IdRef(id=known["model_ref"]))
            return _stored_public(model_id, known, record, with_model)
        raise NotFound(f"model {model_id!r} not found")
    return _public(job, known, _record(session, settings, store, job), with_model)


@router.post("", response_model=ModelAccepted, status_code=202)
def create_model(body: ModelCreate, request: Request, response: Response, session: SessionDep,
                 settings: SettingsDep) -> ModelAccepted:
    """Queue an identification job; poll ``GET /api/models/{id}`` until it is ready or failed."""
    if body.method == "sandwich" and not body.datasets.degenerate:
        raise _invalid("datasets.degenerate", "a sandwich needs the degenerated (step-1) record as well as the sweep")
    job_request = JobRequest.model_validate(body.model_dump())
    recorded = _recorded_on(session, settings, body.datasets.sweep)
    try:
        job = ident_call(session, settings, "jobs/submit", job_request)
    except ApiError as error:
        if error.status_code == 404 and error.fields:  # a referenced dataset that does not exist
            error.status_code, error.code = 422, "validation_error"
        raise
    request.app.state.store.add_model(job["job"], body.method, name=body.name, **recorded)
    response.headers["Location"] = f"/api/models/{job['job']}"
    return ModelAccepted(id=job["job"], status=_STATUS.get(job["status"], "failed"))


def _recorded_on(session, settings, dataset_id: str) -> dict[str, Any]:
    """Stage, axis, plant and run of a dataset that a run recorded (its meta); nothing for an upload."""
    try:
        meta = ident_call(session, settings, "datasets/get", IdRef(id=dataset_id)).get("meta") or {}
    except ApiError:
        return {}  # the submission itself names the missing dataset
    return {"stage": meta.get("stage"), "axis": meta.get("axis"), "plant": meta.get("plant"), "run_id": meta.get("run")}


@router.get("", response_model=ModelsPublic)
def read_models(request: Request, session: SessionDep, settings: SettingsDep, stage: str | None = None,
                axis: str | None = None) -> ModelsPublic:
    """Every model (or those identified on ``stage`` and/or ``axis``): the ident service's jobs, and the
    stored models of jobs it no longer holds."""
    store = request.app.state.store
    jobs = ident_call(session, settings, "jobs/list")["data"]
    records = {record["id"]: record for record in ident_call(session, settings, "models/list")["data"]}
    data = []
    for job in jobs:
        known = store.model(job["job"])
        record = records.get((job.get("result") or {}).get("model_id"))
        data.append(_public(job, known, record))
    seen = {job["job"] for job in jobs}
    for known in store.models():
        if known["id"] not in seen and known["model_ref"] in records:
            data.append(_stored_public(known["id"], known, records[known["model_ref"]], with_model=False))
    data = [m for m in data if (stage is None or m.stage == stage) and (axis is None or m.axis == axis)]
    return ModelsPublic(data=data, count=len(data))


@router.get("/{model_id}", response_model=ModelPublic)
def read_model(model_id: str, request: Request, session: SessionDep, settings: SettingsDep) -> ModelPublic:
    return model_public(session, settings, request.app.state.store, model_id, with_model=True)


@router.post("/{model_id}/simulate", response_model=SimulatePublic,
             responses={409: {"model": ErrorBody, "description": "The model is not ready yet"}})
def simulate_model(model_id: str, body: SimulateRequest, request: Request, session: SessionDep,
                   settings: SettingsDep) -> SimulatePublic:
    """Free-run simulation of a ready model: ``y`` has one sample per sample of ``u``."""
    if not body.u:
        raise _invalid("u", "is empty; give at least one sample")
    if len(body.u) > settings.max_samples:
        raise _invalid("u", f"has {len(body.u)} samples; the limit is {settings.max_samples}")
    u = np.asarray(body.u, dtype=np.float64)
    bad = np.flatnonzero(~np.isfinite(u))
    if bad.size:
        raise _invalid("u", f"sample {int(bad[0])} is {body.u[int(bad[0])]!r}; every sample must be finite")
    model = model_public(session, settings, request.app.state.store, model_id, with_model=True)
    if model.status != "ready":
        raise ApiError(409, "not_ready", f"model {model_id!r} is {model.status}, not ready")
    record = {"model": model.model}
    y = np.asarray(simulate_json(record["model"], u), dtype=np.float64)
    if not np.all(np.isfinite(y)):
        raise ApiError(422, "validation_error", "u: the simulation diverged (non-finite output)",
                       [FieldErrorBody(field="u", message="the simulation diverged")])
    return SimulatePublic(y=y.tolist())
