"""JSON messages on the bus, as pydantic models (the REST layer reuses them).

Requests are validated on arrival; a request that fails validation gets an
:class:`ErrorReply` with code ``invalid`` naming the field.
"""

from __future__ import annotations

from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field

PROTOCOL_VERSION = "1.0"

ErrorCode = Literal["invalid", "busy", "lease", "fault", "watchdog", "aborted", "not_found", "unsupported", "internal"]


class Message(BaseModel):
    """Base of every bus message: unknown fields are errors, not silently dropped."""

    model_config = ConfigDict(extra="forbid")


class ErrorReply(Message):
    """The one error body on the bus (sent with ``query.reply_err``)."""

    code: ErrorCode
    message: str
    field: str | None = Field(None, description="Dotted path of the offending field, when one is to blame.")
    limit: float | str | None = Field(None, description="The limit the value broke, when there is one.")


class AxisInfo(Message):
    name: str
    input_range: tuple[float, float] = Field(description="Rated command range, V. Commands outside are clamped and counted.")
    output_range: tuple[float, float] = Field(description="Rated stroke, µm (references must stay inside).")
    sensor_range: tuple[float, float] = Field(description="Sensor/ADC range, µm.")
    input_unit: str = "V"
    output_unit: str = "um"


class StageInfo(Message):
    id: str
    protocol_version: str = PROTOCOL_VERSION
    plant: str = Field(description="Plant name for simulated stages, model/driver name otherwise.")
    simulated: bool
    sample_rate: float = Field(description="Hz.")
    axes: list[AxisInfo]
    internal_signals: list[str] = Field(default_factory=list, description="True intermediate signals (simulated only).")
    max_samples: int
    watchdog_ms: float
    capabilities: list[Literal["playback", "remote_loop", "colocated_loop"]]
    controllers: list[str] = Field(default_factory=list, description="Controller types the co-located executor runs.")


StageState = Literal["idle", "running", "aborting", "fault"]


class StageStatus(Message):
    id: str
    state: StageState
    operation: str | None = None
    owner: str | None = None
    fault: str | None = None
    saturation_counts: dict[str, int]
    last_applied: dict[str, float]
    position: dict[str, float] = Field(default_factory=dict, description="Measured position per axis (µm) while idle "
                                       "(optional: a stage may leave it empty; docs/stage-protocol.md §6).")


class AcquireRequest(Message):
    owner: str = Field(min_length=1, max_length=200)
    ttl_s: float = Field(30.0, gt=0, le=3600, description="Lease lifetime; every operation under the lease renews it.")
    lease: str | None = Field(None, max_length=200, description="The current lease's token: renews that lease. "
                              "Without it a held stage is busy, whoever asks (the token, not the owner, is the capability).")
    owner_alive: str | None = Field(
        None, max_length=300, pattern=r"^piezolab/[A-Za-z0-9_/-]+/alive$",
        description="The holder's liveliness key (e.g. piezolab/control/control1/alive): when its token goes, "
                    "the stage stops what runs under the lease, goes to its safe state and frees the lease.")


class AbortRequest(Message):
    safe: bool = Field(False, description="STOP (halt): also an idle stage ramps from its last command to its safe state.")


class LeaseReply(Message):
    lease: str
    owner: str
    expires_in_s: float


class ReleaseRequest(Message):
    lease: str


class PlaybackRequest(Message):
    """Sent in the JSON header of the frame that carries the waveform (columns ``<axis>.command``)."""

    lease: str | None = None
    chunk_samples: int = Field(65536, ge=1, le=1_000_000)
    include_internal: bool = Field(True, description="Also return the true intermediate signals (simulated stages).")
    reset: bool = Field(False, description="Simulated stages: return to rest (and re-seed) before playing.")


class ControllerSpec(Message):
    model_config = ConfigDict(extra="allow")
    type: str


class LoopRunRequest(Message):
    """Co-located closed loop, in the JSON header of the frame carrying ``<axis>.reference`` columns."""

    lease: str | None = None
    controllers: dict[str, dict[str, Any]] = Field(description="Per axis, a controller serialised by piezolab.control.")
    telemetry_block: int = Field(30, ge=1, le=100_000, description="Samples per telemetry frame.")
    chunk_samples: int = Field(65536, ge=1, le=1_000_000)
    include_internal: bool = True
    reset: bool = False
    preposition: dict[str, float] | None = Field(
        None, description="Per loop axis, the set-point r(0) − offset (µm) to settle at before the reference starts.")
    preposition_band_um: float = Field(0.01, gt=0, description="Settled: within ± this of the set-point …")
    preposition_hold_samples: int = Field(30, ge=1, description="… for the last this many samples (1 ms at 30 kHz).")
    preposition_max_samples: int = Field(15_000, ge=0, description="Start the reference anyway after this many "
                                         "samples (summary.preposition_state = timeout).")


class LoopOpenRequest(Message):
    lease: str | None = None
    axes: list[str] = Field(min_length=1)
    watchdog_ms: float | None = Field(None, gt=0, le=60_000, description="Defaults to the stage's watchdog.")
    reset: bool = False


class LoopOpenReply(Message):
    loop: str
    axes: list[str]
    measured: dict[str, float] = Field(description="y(0) per axis, µm: the measurement before the first command.")
    watchdog_ms: float


class LoopCloseRequest(Message):
    loop: str


class LoopSummary(Message):
    """Summary of a playback or closed loop, sent in the last frame's header or as a close reply."""

    n_samples: int
    saturated: dict[str, int]
    fault: str | None = None
    aborted: bool = False
    safe_ramp_samples: int = 0
    preposition_samples: int = Field(0, description="Rows before the run proper (pre-positioning, not scored).")
    preposition_state: Literal["none", "settled", "timeout", "moving"] = Field(
        "none", description="How pre-positioning ended: settled, or timeout (the reference started anyway).")
    stop_requested_at: int | None = Field(
        None, description="Aborted: the rows recorded when the abort reached the loop (a co-located loop "
                          "stops within 30 samples of it).")


class Progress(Message):
    operation: str
    done: int
    total: int


class StageEvent(Message):
    event: Literal["fault", "watchdog", "safe_state", "aborted", "operation_started", "operation_finished"]
    detail: str = ""
