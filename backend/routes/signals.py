"""``/api/signals``: parameter schemas for the form generator, and validated previews."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from fastapi import APIRouter
from pydantic import BaseModel, ConfigDict, Field

from backend.deps import SessionDep, SettingsDep
from backend.errors import ApiError, FieldErrorBody, signal_error
from backend.runs.schemas import SchemaPerSignalType, SignalTypeName
from piezolab.plants.base import INPUT_RANGE, OUTPUT_RANGE
from piezolab.signals import DEFAULT_FS, SIGNAL_TYPES, SignalValidationError, design, signal_schemas
from services.bus.messages import StageInfo
from services.bus.rpc import RemoteError
from services.stage.client import StageClient

router = APIRouter(prefix="/signals", tags=["signals"])

KEY_CHUNK = r"^[A-Za-z0-9_-]+$"  # a stage or axis id is one Zenoh key chunk (services/bus/keys.py)
# Without a stage, the xt-stage's rated ranges (PLANT.md): commands in V, references in µm.
DEFAULT_RANGES = {"command": INPUT_RANGE, "reference": OUTPUT_RANGE}


class PreviewRequest(SchemaPerSignalType, BaseModel):
    model_config = ConfigDict(extra="forbid", allow_inf_nan=False)

    type: SignalTypeName = Field(description="Signal type, a key of GET /api/signals/schemas.",
                                 examples=["degenerated"])
    params: dict[str, Any] = Field(default_factory=dict, description="Parameters; missing ones take the paper's values.")
    fs: float | None = Field(None, ge=1.0, le=10_000_000.0,
                             description="Sample rate, Hz, 1 Hz to 10 MHz (default: the stage's, else 30 kHz).")
    stage: str | None = Field(None, min_length=1, max_length=64, pattern=KEY_CHUNK,
                              description="Check the range against this stage's axis instead of the xt-stage defaults.")
    axis: str | None = Field(None, min_length=1, max_length=64, pattern=KEY_CHUNK,
                             description="Axis of the stage whose range applies (default: its first).")
    max_points: int = Field(2000, ge=2, le=200_000, description="Most samples returned; longer signals are decimated.")


class PreviewPublic(BaseModel):
    type: str
    quantity: str = Field(description="command (V) or reference (µm).")
    unit: str
    fs: float
    n_samples: int
    value_range: list[float] = Field(min_length=2, max_length=2, description="[low, high] the signal was checked "
                                     "against (V for commands, µm for references).")
    decimation: int = Field(description="Every decimation-th sample is returned.")
    samples: list[float]
    min: float
    max: float
    warnings: list[str]


def _invalid(field: str, message: str) -> ApiError:
    return ApiError(422, "validation_error", f"{field}: {message}", [FieldErrorBody(field=field, message=message)])


def _stage_info(session, stage_id: str) -> StageInfo:
    try:
        return StageClient(session, stage_id, timeout_s=3.0).info()
    except (RemoteError, ValueError) as error:
        raise _invalid("stage", f"stage {stage_id!r} is not on the bus ({error})") from None


def _value_range(info: StageInfo | None, axis: str | None, quantity: str) -> tuple[float, float]:
    if info is None:
        if axis is not None:
            raise _invalid("axis", "an axis needs a stage")
        return DEFAULT_RANGES[quantity]
    axes = {a.name: a for a in info.axes}
    chosen = axes.get(axis) if axis is not None else info.axes[0]
    if chosen is None:
        raise _invalid("axis", f"stage {info.id!r} has no axis {axis!r}; its axes: {', '.join(axes)}")
    return tuple(chosen.input_range if quantity == "command" else chosen.output_range)


@router.get("/schemas", response_model=dict[str, dict[str, Any]])
def read_signal_schemas() -> dict[str, dict[str, Any]]:
    """JSON schema of each signal type's parameters, with ``x-quantity`` and ``x-unit``."""
    return signal_schemas()


@router.post("/preview", response_model=PreviewPublic)
def preview_signal(request: PreviewRequest, session: SessionDep, settings: SettingsDep) -> PreviewPublic:
    """Design the signal as a run would, without playing it; 422 names every bad field."""
    kind = SIGNAL_TYPES.get(request.type)
    info = _stage_info(session, request.stage) if request.stage is not None else None
    fs = request.fs if request.fs is not None else (info.sample_rate if info else DEFAULT_FS)
    value_range = _value_range(info, request.axis, kind.quantity) if kind else None
    try:
        signal = design(request.type, request.params, fs, value_range=value_range,
                        max_samples=info.max_samples if info else settings.max_samples)
    except SignalValidationError as error:
        raise signal_error(error) from None
    samples = signal.samples
    step = max(1, math.ceil(len(samples) / request.max_points))
    return PreviewPublic(
        type=signal.type, quantity=signal.quantity, unit=signal.unit, fs=signal.fs, n_samples=len(samples),
        value_range=list(value_range), decimation=step, samples=np.asarray(samples[::step]).tolist(),
        min=float(samples.min()), max=float(samples.max()), warnings=list(signal.warnings),
    )
