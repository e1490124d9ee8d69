"""What a run will play, designed and checked at submission (so a 422 names the field).

Signals are designed against the stage's rated ranges: commands against each axis'
``input_range`` (V), references against its ``output_range`` (µm). The same functions run
again when the run starts, so a queued run plays exactly what was checked.
"""

from __future__ import annotations

import numpy as np

from backend.errors import ApiError, FieldErrorBody, signal_field_path
from backend.runs.schemas import IdentificationRunCreate, SignalSpec, TrackingRunCreate
from piezolab.identify.step2 import PROPOSED_SIGNALS
from piezolab.signals import SignalValidationError, design
from services.bus.messages import StageInfo

# The identification procedure's records (piezolab.identify.step2.PROPOSED_SIGNALS): step 1,
# step 2, the extra pulse sweep, the held-out chirp; and the paper's validation signal.


def _proposed(name: str) -> SignalSpec:
    kind, params = PROPOSED_SIGNALS[name]
    return SignalSpec(type=kind, params=dict(params))


DEFAULT_SIGNALS: dict[str, SignalSpec] = {
    "degenerate": _proposed("degenerated"),
    "sweep": _proposed("swept_sine"),
    "heldout": _proposed("heldout"),
    "validation": SignalSpec(type="xt_validation"),
}
DEFAULT_EXTRA = [_proposed("pulse_sweep")]
# Play order: the records of step 1 and step 2 first, the ones only scored last.
RECORD_ORDER = ("degenerate", "sweep", "extra", "heldout", "validation")


def invalid(field: str, message: str, limit: float | str | None = None) -> ApiError:
    return ApiError(422, "validation_error", f"{field}: {message}", [FieldErrorBody(field=field, message=message, limit=limit)])


def _axis_info(info: StageInfo, axis: str, field: str):
    for candidate in info.axes:
        if candidate.name == axis:
            return candidate
    raise invalid(field, f"stage {info.id!r} has no axis {axis!r}; its axes: {[a.name for a in info.axes]}")


def design_checked(spec: SignalSpec, fs: float, value_range: tuple[float, float], max_samples: int,
                   field: str) -> np.ndarray:
    """Design one signal; a rejection becomes a 422 whose fields are under ``field``."""
    try:
        return design(spec.type, spec.params, fs, value_range=value_range, max_samples=max_samples).samples
    except SignalValidationError as error:
        fields = [FieldErrorBody(field=f"{field}.{signal_field_path(e.field)}", message=e.message, limit=e.limit)
                  for e in error.errors]
        raise ApiError(422, "validation_error", "; ".join(f"{f.field}: {f.message}" for f in fields) or str(error),
                       fields) from None


def identification_records(spec: IdentificationRunCreate, info: StageInfo,
                           max_samples: int) -> dict[str, dict[str, np.ndarray]]:
    """Per axis, role -> command samples (V), in play order; roles of extras are ``extra.0``, ``extra.1``, …"""
    out: dict[str, dict[str, np.ndarray]] = {}
    total = 0
    for axis, axis_spec in spec.axes.items():
        prefix = f"axes.{axis}.signals"
        limits = tuple(_axis_info(info, axis, f"axes.{axis}").input_range)
        signals = axis_spec.signals
        records: dict[str, np.ndarray] = {}
        for role in RECORD_ORDER:
            if role == "extra":
                extras = signals.extra if signals.extra is not None else DEFAULT_EXTRA
                for i, extra in enumerate(extras):
                    records[f"extra.{i}"] = design_checked(extra, info.sample_rate, limits, max_samples,
                                                           f"{prefix}.extra.{i}")
                continue
            chosen = getattr(signals, role) or DEFAULT_SIGNALS[role]
            records[role] = design_checked(chosen, info.sample_rate, limits, max_samples, f"{prefix}.{role}")
        total += sum(len(values) for values in records.values())
        out[axis] = records
    if total > max_samples:
        raise invalid("axes", f"the run plays {total} samples in all; the limit is {max_samples}", max_samples)
    return out


def tracking_references(spec: TrackingRunCreate, info: StageInfo, max_samples: int) -> dict[str, np.ndarray]:
    """Per axis, what the stage plays (µm): ``repeat`` passes of the reference, checked against the axis'
    rated stroke; all axes equally long, and ``max_samples`` applies to the repeated length."""
    refs = {}
    for axis, axis_spec in spec.axes.items():
        limits = tuple(_axis_info(info, axis, f"axes.{axis}").output_range)
        one_pass = design_checked(axis_spec.reference, info.sample_rate, limits, max_samples,
                                  f"axes.{axis}.reference")
        played = len(one_pass) * axis_spec.repeat
        if played > max_samples:
            raise invalid(f"axes.{axis}.repeat", f"{axis_spec.repeat} passes of {len(one_pass)} samples are {played} "
                          f"samples; the limit is {max_samples}", max_samples // len(one_pass))
        refs[axis] = np.tile(one_pass, axis_spec.repeat)
        start = float(refs[axis][0]) - axis_spec.initial_offset_um
        if not limits[0] <= start <= limits[1]:
            raise invalid(f"axes.{axis}.initial_offset_um",
                          f"pre-positions at r(0) − offset = {start:g} µm, outside the axis' stroke {list(limits)} µm",
                          limits[0] if start < limits[0] else limits[1])
    lengths = {axis: len(values) for axis, values in refs.items()}
    if len(set(lengths.values())) > 1:
        raise invalid("axes", f"every axis' reference (all its passes) must have the same length; got {lengths}")
    return refs
