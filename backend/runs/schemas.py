"""Run specs and the public shape of a run (docs/rest.md, "Runs" and "Batches").

The specs are checked here, before anything is queued, so that a 422 names the field:
the signals and references are designed against the stage's rated ranges at submission.
"""

from __future__ import annotations

from typing import Annotated, Any, Literal, Union

from pydantic import BaseModel, ConfigDict, Field, GetJsonSchemaHandler, WithJsonSchema, model_validator

from piezolab.control import CONTROLLER_TYPES
from piezolab.identify.procedure import check_options
from piezolab.identify.registry import DEFAULT_METHODS
from piezolab.identify.registry import METHODS as METHOD_TABLE
from piezolab.signals import SIGNAL_TYPES
from services.bus.messages import LoopOpenRequest, Message
from services.control.messages import AxisTracking, Placement, ReferenceSpec
from services.ident.messages import Method

RunKind = Literal["identification", "tracking"]
RunStatus = Literal["queued", "running", "succeeded", "failed", "aborted", "interrupted"]
TERMINAL_STATUSES = ("succeeded", "failed", "aborted", "interrupted")
METHODS: tuple[str, ...] = DEFAULT_METHODS  # piezolab.identify.registry


class Strict(Message):
    """A run spec's part: unknown fields are errors (a typo must not be dropped silently), and so
    are NaN and infinities (JSON parsers accept them; no run means them)."""

    model_config = ConfigDict(extra="forbid", allow_inf_nan=False)


SignalTypeName = Literal[tuple(SIGNAL_TYPES)]  # piezolab.signals: the one list


class SchemaPerSignalType:
    """The JSON schema of a signal spec: one variant per signal type, whose ``params`` is that
    type's parameter model (piezolab.signals), the model ``design`` validates them with.

    The body stays ``{"type", "params": {...}}`` and ``params`` a plain dict: ``design`` checks it
    at submission (backend/runs/plan.py), its errors naming ``params.<name>``. What no schema
    says is checked there too: rules between parameters (e.g. ``m_A > 2·m_f``), the stage's
    range, its sample rate (Nyquist) and its ``max_samples``."""

    @classmethod
    def __get_pydantic_json_schema__(cls, core_schema, handler: GetJsonSchemaHandler) -> dict[str, Any]:
        own = handler.resolve_ref_schema(handler(core_schema))
        # The generator's own entry point gives each parameter model one component ($ref); the
        # handler alone (pydantic's for this model) would inline it into every signal spec.
        generator = getattr(handler, "generate_json_schema", None)
        schema_of = generator.generate_inner if generator is not None else handler
        # The model's other fields (a preview's fs, stage, …) stay in every variant as they are.
        others = {key: value for key, value in own.get("properties", {}).items() if key not in ("type", "params")}
        variants = [{"type": "object", "title": name, "additionalProperties": False,
                     "required": sorted({"type", *own.get("required", [])}),
                     "properties": {"type": {"const": name},
                                    "params": schema_of(kind.params_model.__pydantic_core_schema__), **others}}
                    for name, kind in SIGNAL_TYPES.items()]
        return {"title": own["title"], "description": own.get("description", ""), "oneOf": variants}


class SignalSpec(SchemaPerSignalType, Strict):
    """A signal of piezolab.signals: its type and its parameters (omitted ones take the paper's values)."""

    type: SignalTypeName = Field(description="A signal type of piezolab.signals (GET /api/signals/schemas).")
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

    @model_validator(mode="after")
    def _options_are_the_methods(self) -> "IdentificationRunCreate":
        # Before the run is queued (and the stage plays its records), not when its jobs start.
        for method in self.methods:
            if METHOD_TABLE[method]["options"]:  # the methods the run passes its options to
                check_options(method, self.options)
        return self


# The controller JSON stays a dict (services/control/checks.py checks it, the control service builds it);
# the schema names its types, which that check refuses otherwise (422 on controller.type). Its other
# fields are the controller's constructor's (piezolab.control), checked by building it.
ControllerJson = Annotated[dict[str, Any], WithJsonSchema({
    "type": "object", "required": ["type"], "additionalProperties": True,
    "properties": {"type": {"enum": sorted(CONTROLLER_TYPES), "description": "A controller type of piezolab.control "
                                                                                "(GET /api/registry)."}}})]


# The control service's ReferenceSpec and AxisTracking with their types named in the schema:
# subclasses, so that the control service's TrackingRequest takes them as they are.
class TrackingReference(SchemaPerSignalType, ReferenceSpec):
    """A tracking run's reference (µm): a signal of piezolab.signals and its parameters."""

    type: SignalTypeName = Field(description=ReferenceSpec.model_fields["type"].description)


class TrackingAxis(AxisTracking):
    """One axis of a tracking run: its controller, the reference it tracks, how to start and how often."""

    controller: ControllerJson = Field(description=AxisTracking.model_fields["controller"].description)
    reference: TrackingReference


# The stage's bound on a loop's watchdog (LoopOpenRequest): a remote run above it would fail when it starts.
MAX_WATCHDOG_MS = next(rule.le for rule in LoopOpenRequest.model_fields["watchdog_ms"].metadata
                       if getattr(rule, "le", None) is not None)


class TrackingRunCreate(RunCommon):
    kind: Literal["tracking"]
    placement: Placement = "colocated"
    axes: dict[str, TrackingAxis] = Field(min_length=1)
    watchdog_ms: float | None = Field(None, gt=0, le=MAX_WATCHDOG_MS,
                                      description="Remote placement: the stage's watchdog for this run (at most "
                                                  "60 s, as the stage takes it).")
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
