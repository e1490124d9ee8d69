"""Requests of the control service (the REST layer reuses them for tracking runs)."""

from __future__ import annotations

from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field

Placement = Literal["colocated", "remote"]


class Strict(BaseModel):
    # NaN and infinities are refused like unknown fields: JSON parsers accept them, no run means them.
    model_config = ConfigDict(extra="forbid", allow_inf_nan=False)


class ReferenceSpec(Strict):
    type: str = Field(description="A signal type of piezolab.signals, e.g. xt_reference (µm).")
    params: dict[str, Any] = Field(default_factory=dict)


class AxisTracking(Strict):
    controller: dict[str, Any] = Field(
        description="Controller JSON ({'type': …, …}). 'model': '<id>' is replaced by that model's JSON from the "
                    "identification service (for a compound controller: a second_order model, whose m/T, c/T, k/T become "
                    "its linear part); 'reference': 'auto' by the axis' reference samples (preview): every pass "
                    "played, except for a compound controller, which gets one pass and repeats it itself.")
    reference: ReferenceSpec
    initial_offset_um: float = Field(0.0, description="Pre-position at r(0) − offset before the reference starts.")
    repeat: int = Field(1, ge=1, le=1000,
                        description="Play the reference this many times in a row; the metrics are of the last pass "
                                    "(an adaptive controller needs cycles to learn, PAPER-NOTES note 10), with "
                                    "per_pass_max_err_um beside them. The stage's max_samples applies to the whole.")


class TrackingRequest(Strict):
    stage: str = Field(min_length=1, max_length=64, pattern=r"^[A-Za-z0-9_-]+$", description="A stage id (one key chunk).")
    placement: Placement = "colocated"
    axes: dict[str, AxisTracking] = Field(min_length=1)
    ident: str | None = Field(None, description="Identification service the model ids refer to "
                                                "(default: the control service's ident_id setting).")
    name: str = ""
    watchdog_ms: float | None = Field(None, gt=0, description="Remote placement: the stage's watchdog for this run.")
    chunk_samples: int = Field(3000, ge=100, le=1_000_000,
                               description="Co-located placement: samples per recorded chunk (each is also published "
                                           "on runs/<job>/record as it arrives; 3000 = 0.1 s at 30 kHz).")


class RecordRequest(Strict):
    """``runs/record``: rows ``start`` … ``start + rows - 1`` of a finished job's stored record
    (``rows`` omitted: to its end). The reply's frame starts at ``start`` and its header has the
    record's ``n_samples``."""

    job: str
    start: int = Field(0, ge=0)
    rows: int | None = Field(None, gt=0)
