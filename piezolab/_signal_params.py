"""Typed, validated parameter sets of the signal generators (pydantic v2 models).

Private helper of :mod:`piezolab.signals`; import the public names from there.

Every model is frozen, forbids unknown fields (so a typo is an error, not a silently
ignored setting), accepts finite numbers only, and documents every field with its unit:
the web console builds its forms from these JSON schemas. Defaults are the papers'
values (PAPER-NOTES.md). Units are SI (V, Hz, samples, rad) unless the name says
otherwise (``_um``: micrometres).
"""

from __future__ import annotations

import math
from typing import Annotated, Any, ClassVar

from pydantic import BaseModel, BeforeValidator, ConfigDict, Field, model_validator
from pydantic_core import PydanticCustomError

from piezolab._mseq import MAX_REGISTER_LENGTH, MIN_REGISTER_LENGTH


def _reject_bool(value: Any) -> Any:
    # pydantic's lax mode turns True into 1: for a sample count or a voltage that is
    # always a mistake (a checkbox wired to the wrong field), so refuse it.
    if isinstance(value, bool):
        raise PydanticCustomError("bool_not_number", "Input should be a number, not a boolean")
    return value


Real = Annotated[float, BeforeValidator(_reject_bool)]
Integer = Annotated[int, BeforeValidator(_reject_bool)]


def _limit_error(field: str, message: str, limit: float) -> PydanticCustomError:
    """A model-level error that still names its field (read by field_errors_from_pydantic)."""
    # pydantic fills "{name}" placeholders from the context: the message is already
    # formatted and, being built from numbers and names, holds no braces.
    return PydanticCustomError("signal_limit", message, {"field": field, "limit": limit})


class SignalParams(BaseModel):
    """Base of every parameter set: frozen, no unknown fields, finite numbers only."""

    # Titles are the field names themselves: the form shows "m_A", as in the paper,
    # not pydantic's generated "M A".
    model_config = ConfigDict(
        frozen=True,
        extra="forbid",
        allow_inf_nan=False,
        field_title_generator=lambda name, _info: name,
    )

    #: "command" (a stage input, in V) or "reference" (a position, in µm).
    quantity: ClassVar[str] = "command"
    #: Unit of the generated samples.
    unit: ClassVar[str] = "V"


def _n_samples(default: int) -> Any:
    return Field(default, ge=1, description="Record length (samples)")


def _register_length(default: int) -> Any:
    return Field(
        default,
        ge=MIN_REGISTER_LENGTH,
        le=MAX_REGISTER_LENGTH,
        description="M-sequence shift-register length r; period 2^r − 1 (bits)",
    )


class DegeneratedParams(SignalParams):
    """Step-1 degenerated excitation ``u(k) = m_f + m_A·k + m_f·n(k)`` (XT eq. 5–6, err. 7)."""

    m_A: Real = Field(0.01, gt=0, description="Ramp slope m_A (V/sample); must exceed 2·m_f")
    m_f: Real = Field(0.003, gt=0, description="Inverse-repeat M-sequence amplitude m_f (V)")
    register_length: Integer = _register_length(8)
    n_samples: Integer = _n_samples(700)

    @model_validator(mode="after")
    def _ramp_outruns_sequence(self) -> DegeneratedParams:
        # One M-sequence step changes u by up to 2·m_f; only a steeper ramp keeps u,
        # and so the hysteresis input, monotone rising (XT section 3.2).
        limit = 2.0 * self.m_f
        if not self.m_A > limit:
            raise _limit_error(
                "m_A",
                f"m_A = {self.m_A:g} V/sample must exceed 2·m_f = {limit:g} V/sample "
                f"(m_f = {self.m_f:g} V) for the input to rise monotonically",
                limit,
            )
        return self


class SweptSineParams(SignalParams):
    """Step-2 full-range excitation, a decaying down-chirp (XT eq. 21, erratum 5)."""

    A_m: Real = Field(3.0, ge=0, description="Initial amplitude A_m (V); peak-to-peak 2·A_m")
    f_m: Real = Field(800.0, gt=0, description="Initial (maximum) frequency f_m (Hz)")
    alpha: Real = Field(0.0003, ge=0, description="Amplitude decay α (1/sample), e^(−αk)")
    beta: Real = Field(0.0006, ge=0, description="Frequency decay β (1/sample), f_m·e^(−βk)")
    phi: Real = Field(0.0, description="Phase φ (rad)")
    offset: Real = Field(1.1, description="Offset γ (V), the minimum of the sweep")
    n_samples: Integer = _n_samples(4000)


class XtValidationParams(SignalParams):
    """Validation input u_v of XT section 5: a decaying chirp plus ±pulses (erratum 5, 8)."""

    A: Real = Field(2.5, ge=0, description="Initial amplitude (V); peak-to-peak 2·A")
    f: Real = Field(300.0, gt=0, description="Initial (maximum) frequency (Hz)")
    alpha: Real = Field(0.0006, ge=0, description="Amplitude decay (1/sample)")
    beta: Real = Field(0.0003, ge=0, description="Frequency decay (1/sample)")
    offset: Real = Field(1.1, description="Offset (V), the minimum of the chirp")
    n_samples: Integer = _n_samples(5000)
    pulse_amplitude: Real = Field(10.0, ge=0, description="Pulse height added or subtracted (V)")
    pulse_width: Integer = Field(3, ge=1, description="Pulse width (samples); 3 = 0.1 ms at 30 kHz")
    n_pulses: Integer = Field(10, ge=0, description="Number of pulses, one per equal segment")
    seed: Integer = Field(0, ge=0, description="Seed of the pulse positions and signs")

    @model_validator(mode="after")
    def _pulses_fit(self) -> XtValidationParams:
        if self.n_pulses and self.n_samples // self.n_pulses < self.pulse_width:
            limit = self.n_samples // self.pulse_width
            raise _limit_error(
                "n_pulses",
                f"n_pulses = {self.n_pulses} segments of {self.n_samples} samples are "
                f"shorter than pulse_width = {self.pulse_width} samples; "
                f"at most {limit} pulses fit",
                limit,
            )
        return self


class XtReferenceParams(SignalParams):
    """Tracking reference r(k) of XT section 5 (erratum 5), in micrometres."""

    quantity: ClassVar[str] = "reference"
    unit: ClassVar[str] = "µm"

    amplitude_um: Real = Field(15.0, ge=0, description="Amplitude A (µm); peak-to-peak 2·A")
    f: Real = Field(150.0, gt=0, description="Initial (maximum) frequency (Hz)")
    beta: Real = Field(0.001, ge=0, description="Frequency decay β (1/sample)")
    phase: Real = Field(-math.pi / 4, description="Phase (rad)")
    offset_um: Real = Field(10.0, description="Offset (µm), the minimum of the reference")
    n_samples: Integer = _n_samples(5000)
    shift: Integer = Field(
        0, ge=0, description="Start shift (samples): r_shifted(k) = r(k + shift)"
    )


class StepParams(SignalParams):
    """A single step from ``initial`` to ``final`` at sample ``step_at``."""

    initial: Real = Field(0.0, description="Value before the step (V)")
    final: Real = Field(1.0, description="Value from the step on (V)")
    step_at: Integer = Field(100, ge=0, description="First sample at the final value (samples)")
    n_samples: Integer = _n_samples(1000)

    @model_validator(mode="after")
    def _step_inside_record(self) -> StepParams:
        if self.step_at >= self.n_samples:
            raise _limit_error(
                "step_at",
                f"step_at = {self.step_at} is not inside the record of n_samples = "
                f"{self.n_samples}; at most {self.n_samples - 1}",
                self.n_samples - 1,
            )
        return self


class SineParams(SignalParams):
    """``offset + amplitude·sin(2π·frequency·k/fs + phase)``."""

    amplitude: Real = Field(1.0, ge=0, description="Amplitude (V)")
    frequency: Real = Field(100.0, gt=0, description="Frequency (Hz)")
    offset: Real = Field(2.0, description="Offset (V)")
    phase: Real = Field(0.0, description="Phase (rad)")
    n_samples: Integer = _n_samples(3000)


class MultisineParams(SignalParams):
    """Random-phase multisine with log-spaced tones, scaled to a given peak."""

    f_min: Real = Field(10.0, gt=0, description="Lowest tone (Hz)")
    f_max: Real = Field(1000.0, gt=0, description="Highest tone (Hz)")
    n_tones: Integer = Field(20, ge=1, le=1000, description="Number of log-spaced tones")
    amplitude: Real = Field(1.0, ge=0, description="Peak deviation from the offset (V)")
    offset: Real = Field(2.0, description="Offset (V)")
    seed: Integer = Field(0, ge=0, description="Seed of the random phases")
    n_samples: Integer = _n_samples(30000)

    @model_validator(mode="after")
    def _band(self) -> MultisineParams:
        if not self.f_max > self.f_min:
            raise _limit_error(
                "f_max",
                f"f_max = {self.f_max:g} Hz must exceed f_min = {self.f_min:g} Hz",
                self.f_min,
            )
        return self


class PrbsParams(SignalParams):
    """Two-level pseudo-random binary sequence from the M-sequence."""

    low: Real = Field(1.0, description="Low level (V)")
    high: Real = Field(3.0, description="High level (V)")
    register_length: Integer = _register_length(10)
    samples_per_bit: Integer = Field(3, ge=1, description="Samples each bit is held (samples)")
    n_samples: Integer = _n_samples(3069)

    @model_validator(mode="after")
    def _levels(self) -> PrbsParams:
        if not self.high > self.low:
            raise _limit_error(
                "high", f"high = {self.high:g} V must exceed low = {self.low:g} V", self.low
            )
        return self
