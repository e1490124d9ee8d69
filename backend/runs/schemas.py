"""Run specs and the public shape of a run (docs/rest.md, "Runs" and "Batches").

The specs are checked here, before anything is queued, so that a 422 names the field:
the signals and references are designed against the stage's rated ranges at submission.
"""

from __future__ import annotations

from typing import Annotated, Any, Literal, Union

from pydantic import BaseModel, ConfigDict, Field

from piezolab.identify.registry import DEFAULT_METHODS
from services.bus.messages import Message
from services.control.messages import AxisTracking, Placement
from services.ident.messages import Method

RunKind = Literal["identification", "tracking"]
RunStatus = Literal["queued", "running", "succeeded", "failed", "aborted", "interrupted"]
TERMINAL_STATUSES = ("succeeded", "failed", "aborted", "interrupted")
METHODS: tuple[str, ...] = DEFAULT_METHODS  # piezolab.identify.registry


class Strict(Message):
    """A run spec's part: unknown fields are errors (a typo must not be dropped silently), and so
    are NaN and infinities (JSON parsers accept them; no run means them)."""

    model_config = ConfigDict(extra="forbid", allow_inf_nan=False)


class SignalSpec(Strict):
    type: str = Field(description="A signal type of piezolab.signals (GET /api/signals/schemas).")
    params: dict[str, Any] = Field(default_factory=dict)


class IdentificationSignals(Strict):
    """The records an identification run plays (commands, V). Omitted ones take the paper's defaults."""

    degenerate: SignalSpec | None = Field(None, description="Step 1: the degenerated ramp + inverse-repeat M-sequence.")
    sweep: SignalSpec | None = Field(None, description="Step 2: the swept decaying sine (eq. 21).")
    validation: SignalSpec | None = Field(None, description="Scored after the fit: the sweep with pulses.")
    heldout: SignalSpec | None = Field(None, description="Chooses the hysteresis family (not the validation record).")
    extra: list[SignalSpec] | None = Field(None, max_length=8,
                                           description="Further step-2 records (default: the sweep with ±10 V pulses).")


class AxisIdentification(Strict):
    signals: IdentificationSignals = Field(default_factory=IdentificationSignals)


class RunCommon(Strict):
    stage: str = Field(min_length=1, max_length=64, pattern=r"^[A-Za-z0-9_-]+$",
                       description="The stage's id (one Zenoh key chunk: letters, digits, _ and -).")
    name: str = Field("", max_length=200)
    ref: str | None = Field(None, max_length=64, pattern=r"^[A-Za-z0-9_-]+$",
                            description="In a batch: the name later runs' 'run:<ref>/<axis>/<method>' models use.")
    queue: bool = Field(True, description="False: answer 409 busy instead of queueing behind the stage's running run.")


class IdentificationRunCreate(RunCommon):
    kind: Literal["identification"]
    axes: dict[str, AxisIdentification] = Field(min_length=1)
    methods: list[Method] = Field(default_factory=lambda: list(METHODS), min_length=1)
    options: dict[str, Any] = Field(default_factory=dict, description="Estimator settings, e.g. {'family': 'auto'}.")


class TrackingRunCreate(RunCommon):
    kind: Literal["tracking"]
    placement: Placement = "colocated"
    axes: dict[str, AxisTracking] = Field(min_length=1)
    watchdog_ms: float | None = Field(None, gt=0, description="Remote placement: the stage's watchdog for this run.")
    allow_foreign_model: bool = Field(False, description="Use a model identified on another stage or axis "
                                                         "(refused otherwise: backend/runs/provenance.py).")


RunCreate = Annotated[Union[IdentificationRunCreate, TrackingRunCreate], Field(discriminator="kind")]


class RunAccepted(BaseModel):
    id: str
    status: RunStatus


class RunPublic(BaseModel):
    id: str
    kind: RunKind
    stage: str
    name: str
    status: RunStatus
    progress: float = Field(description="0 … 1")
    message: str = ""
    reason: str | None = Field(None, description="Why the run ended as it did (every state but succeeded).")
    metrics: dict[str, Any] | None = None
    models: dict[str, dict[str, str]] | None = Field(None, description="Per axis, method -> model id "
                                                     "(produced by an identification run, used by a tracking run).")
    datasets: dict[str, dict[str, Any]] | None = None
    spec: dict[str, Any]
    batch: str | None = None
    ref: str | None = None
    created: float
    started: float | None = None
    finished: float | None = None
    samples: int = Field(0, description="Samples recorded in the run's log so far.")
    log: str | None = Field(None, description="URL of the MCAP log once it exists.")
    summary: dict[str, Any] | None = Field(None, description="The stage's summary of each recorded operation.")
    records: dict[str, dict[str, list[int]]] | None = Field(
        None, description="Identification runs: per axis, role -> [first, end) sample of that record in the log "
                          "(GET /api/runs/{id}/data?start=&end= reads one).")


class RunsPublic(BaseModel):
    data: list[RunPublic]
    count: int


class BatchCreate(Strict):
    name: str = Field(min_length=1, max_length=200)
    description: str = Field("", max_length=4000)
    runs: list[RunCreate] = Field(min_length=1, max_length=500, description="Queued in this order.")


class BatchRunRef(BaseModel):
    id: str
    status: RunStatus
    ref: str | None = None


class BatchAccepted(BaseModel):
    id: str
    name: str
    runs: list[BatchRunRef]


class BatchPublic(BaseModel):
    id: str
    name: str
    description: str = ""
    status: str = Field(description="running while any run is queued or running; then succeeded or failed.")
    created: float
    runs: list[RunPublic]


class BatchesPublic(BaseModel):
    data: list[BatchPublic]
    count: int
