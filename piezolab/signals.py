"""Excitation and reference signals: pure functions of typed, validated parameters.

Every generator ``name(params, fs) -> ndarray`` returns float64 samples at the sample
rate ``fs`` (Hz) and checks nothing beyond its parameter model; :func:`design` is the
validating entry point used by the console and REST (range, Nyquist, length), and
:func:`validate_samples` applies the same sample-level checks to any waveform.

Signal types (the names are a REST contract):

=================  ====================================================  ====================
name               formula                                               reference
=================  ====================================================  ====================
``degenerated``    u(k) = m_f + m_A·k + m_f·n(k), n inverse-repeat M-seq  XT eq. 5–6, err. 7
``swept_sine``     u2(k) = A_m e^(−αk)[sin(φ_k + φ) + 1] + γ, down-chirp  XT eq. 21, err. 5
``xt_validation``  the same chirp form plus seeded ±pulses                XT §5, errata 5, 8
``xt_reference``   r(k) = A[sin(φ(k) + phase) + 1] + offset (µm)          XT §5, erratum 5
``step``           initial, then final from step_at
``sine``           offset + amplitude·sin(2π f k/fs + phase)
``multisine``      random-phase, log-spaced tones, scaled to a peak
``prbs``           two-level sequence from the M-sequence
=================  ====================================================  ====================

In the chirps the phase is the running sum of an instantaneous frequency
``f(k) = f0·e^(−βk)`` Hz, ``φ(k) = 2π·Ts·Σ_{j<k} f(j)`` (erratum 5): the printed
``sin(2π f e^(−βk) k)`` aliases and, with the printed negative decays, leaves the
stage's range; :func:`literal_xt_sweep` keeps that form only to show why.

The generators live in ``_waveforms.py``, the parameter models in ``_signal_params.py``,
the errors and sample checks in ``_signal_checks.py`` and the sequences in ``_mseq.py``;
this module registers them and is the one to import.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from piezolab._mseq import inverse_repeat_mseq, mseq
from piezolab._signal_checks import (
    DEFAULT_MAX_SAMPLES,
    FieldError,
    SignalValidationError,
    check_fs,
    validate_samples,
)
from piezolab._signal_params import (
    DegeneratedParams,
    MultisineParams,
    PrbsParams,
    SignalParams,
    SineParams,
    StepParams,
    SweptSineParams,
    XtReferenceParams,
    XtValidationParams,
)
from piezolab._waveforms import (
    DEFAULT_FS,
    XT_Y_SHIFT,
    LiteralSweep,
    MonotoneCheck,
    _coerce,
    _multisine_tones,
    _pulse_indices,
    _sweep_frequency,
    _sweep_phase,
    check_monotone_through,
    degenerated,
    literal_xt_sweep,
    multisine,
    prbs,
    sine,
    step,
    swept_sine,
    xt_reference,
    xt_validation,
)

__all__ = [
    "DEFAULT_FS", "DEFAULT_MAX_SAMPLES", "SIGNAL_TYPES", "XT_Y_SHIFT",
    "DegeneratedParams", "DesignedSignal", "FieldError", "LiteralSweep", "MonotoneCheck",
    "MultisineParams", "PrbsParams", "SignalParams", "SignalType", "SignalValidationError",
    "SineParams", "StepParams", "SweptSineParams", "XtReferenceParams", "XtValidationParams",
    "check_monotone_through", "degenerated", "design", "inverse_repeat_mseq",
    "literal_xt_sweep", "mseq", "multisine", "prbs", "signal_schemas", "sine", "step",
    "swept_sine", "validate_samples", "xt_reference", "xt_validation",
]
# _sweep_phase and _pulse_indices are re-exported for the tests (like scipy's _chirp_phase).


# --- range diagnostics: which parameter drives a sample out of range --------------------

Explainer = Callable[[Any, str, np.ndarray, int, float, str], FieldError | None]


def _explain_ramp(p: DegeneratedParams, side, samples, index, limit, unit) -> FieldError | None:
    if side == "below":
        return None  # no parameter shifts the ramp down; report the sample
    fitting = int(np.flatnonzero(samples > limit)[0])
    return FieldError(
        "n_samples",
        f"the ramp reaches {samples[index]:.6g} {unit} at sample {index}, above the range "
        f"maximum {limit:g} {unit}; at most {fitting} samples fit (n_samples = {p.n_samples})",
        float(fitting),
    )


def _amplitude_explainer(amplitude: str, offset: str, peak_to_peak: bool) -> Explainer:
    """Blame the offset when it alone is outside the range, the amplitude otherwise."""

    def explain(p, side, samples, index, limit, unit) -> FieldError:
        value, word = samples[index], "maximum" if side == "above" else "minimum"
        center = getattr(p, offset)
        head = (
            f"sample {index} reaches {value:.6g} {unit}, {side} the range {word} {limit:g} {unit}"
        )
        offset_outside = center > limit if side == "above" else center < limit
        if offset_outside or (peak_to_peak and side == "below"):
            message = f"{head}; {offset} = {center:g} {unit} itself is {side} it"
            return FieldError(offset, message, limit)
        room = abs(limit - center) / (2.0 if peak_to_peak else 1.0)
        return FieldError(
            amplitude,
            f"{head}; with {offset} = {center:g} {unit}, {amplitude} = "
            f"{getattr(p, amplitude):g} {unit} should be at most {room:.6g} {unit}",
            room,
        )

    return explain


def _level_explainer(*levels: str) -> Explainer:
    """For piecewise-constant signals: name the level parameter that is out of range."""

    def explain(p, side, samples, index, limit, unit) -> FieldError:
        name = next(n for n in levels if getattr(p, n) == samples[index])
        word = "maximum" if side == "above" else "minimum"
        value = getattr(p, name)
        message = f"{name} = {value:g} {unit} is {side} the range {word} {limit:g} {unit}"
        return FieldError(name, message, limit)

    return explain


# --- registry and the validating entry point --------------------------------------------


@dataclass(frozen=True)
class SignalType:
    """A registered signal: parameter model, generator and what validation needs to know.

    ``frequency(params, fs) -> (field, Hz)`` gives the instantaneous frequency (scalar
    or per sample) for the Nyquist check; ``intended_saturation(params)`` the indices
    allowed to leave the range; ``explain`` names the parameter behind a range violation.
    """

    name: str
    params_model: type[SignalParams]
    generate: Callable[[Any, float], np.ndarray]
    frequency: Callable[[Any, float], tuple[str, float | np.ndarray]] | None = None
    intended_saturation: Callable[[Any], np.ndarray] | None = None
    explain: Explainer | None = None

    @property
    def quantity(self) -> str:
        return self.params_model.quantity


SIGNAL_TYPES: dict[str, SignalType] = {
    kind.name: kind
    for kind in (
        SignalType("degenerated", DegeneratedParams, degenerated, explain=_explain_ramp),
        SignalType(
            "swept_sine", SweptSineParams, swept_sine,
            frequency=lambda p, fs: ("f_m", _sweep_frequency(p.f_m, p.beta, p.n_samples)),
            explain=_amplitude_explainer("A_m", "offset", peak_to_peak=True),
        ),
        SignalType(
            "xt_validation", XtValidationParams, xt_validation,
            frequency=lambda p, fs: ("f", _sweep_frequency(p.f, p.beta, p.n_samples)),
            intended_saturation=_pulse_indices,
            explain=_amplitude_explainer("A", "offset", peak_to_peak=True),
        ),
        SignalType(
            "xt_reference", XtReferenceParams, xt_reference,
            frequency=lambda p, fs: (
                "f", _sweep_frequency(p.f, p.beta, p.n_samples, start=p.shift)
            ),
            explain=_amplitude_explainer("amplitude_um", "offset_um", peak_to_peak=True),
        ),
        SignalType("step", StepParams, step, explain=_level_explainer("initial", "final")),
        SignalType(
            "sine", SineParams, sine,
            frequency=lambda p, fs: ("frequency", p.frequency),
            explain=_amplitude_explainer("amplitude", "offset", peak_to_peak=False),
        ),
        SignalType(
            "multisine", MultisineParams, multisine,
            # The top tone is f_max, or f_min when there is only one.
            frequency=lambda p, fs: (
                "f_max" if p.n_tones > 1 else "f_min", _multisine_tones(p)[-1]
            ),
            explain=_amplitude_explainer("amplitude", "offset", peak_to_peak=False),
        ),
        SignalType("prbs", PrbsParams, prbs, explain=_level_explainer("low", "high")),
    )
}


def signal_schemas() -> dict[str, dict[str, Any]]:
    """JSON schema of each signal type's parameters, plus its quantity and unit."""
    return {
        name: {
            **kind.params_model.model_json_schema(),
            "x-quantity": kind.params_model.quantity,
            "x-unit": kind.params_model.unit,
        }
        for name, kind in SIGNAL_TYPES.items()
    }


@dataclass(frozen=True, eq=False)
class DesignedSignal:
    """A validated signal: its type, parameters, sample rate (Hz) and samples.

    ``intended_saturation`` holds the indices of samples allowed to leave the value
    range (XT's pulses, erratum 8); ``warnings`` says how many of them will saturate.
    ``samples`` and ``intended_saturation`` are read-only.
    """

    type: str
    params: SignalParams
    fs: float
    samples: np.ndarray
    warnings: tuple[str, ...] = ()
    intended_saturation: np.ndarray = field(default_factory=lambda: np.empty(0, np.intp))

    @property
    def quantity(self) -> str:
        return self.params.quantity

    @property
    def unit(self) -> str:
        return self.params.unit


def design(
    signal_type: str,
    params: SignalParams | Mapping[str, Any] | None = None,
    fs: float = DEFAULT_FS,
    *,
    value_range: tuple[float, float] | None = None,
    max_samples: int = DEFAULT_MAX_SAMPLES,
) -> DesignedSignal:
    """Validate parameters, generate the signal and check it; the console's entry point.

    Parameters
    ----------
    signal_type : str
        A key of :data:`SIGNAL_TYPES`.
    params : mapping or params model, optional
        Parameters (defaults: the paper's values). Unknown fields, wrong types and
        non-finite numbers are rejected.
    fs : float
        Sample rate (Hz), finite and > 0.
    value_range : (low, high), optional
        Range every sample must stay in (V for commands, µm for references), except
        the signal's intended saturation; None skips the range check.
    max_samples : int
        Longest record accepted.

    Raises
    ------
    SignalValidationError
        Listing every reason: unknown type, bad parameters, n_samples above
        ``max_samples``, a frequency at or above fs/2, samples outside ``value_range``
        (naming the parameter that drives them where it can be told).
    """
    errors = check_fs(fs)
    kind = SIGNAL_TYPES.get(signal_type) if isinstance(signal_type, str) else None
    if kind is None:
        known = ", ".join(SIGNAL_TYPES)
        message = f"unknown signal type {signal_type!r}; known types: {known}"
        errors.append(FieldError("type", message, known))
        raise SignalValidationError(errors)
    context = f"{kind.name} signal"
    try:
        p = _coerce(kind.params_model, params)
        # Re-validate given models too: model_construct() can bypass validation.
        p = kind.params_model.model_validate(p.model_dump())
    except SignalValidationError as error:
        raise SignalValidationError(errors + error.errors, context) from None
    if p.n_samples > max_samples:
        errors.append(
            FieldError(
                "n_samples",
                f"n_samples = {p.n_samples} exceeds the maximum of {max_samples} samples",
                float(max_samples),
            )
        )
    if errors:  # bad fs or too long: do not generate
        raise SignalValidationError(errors, context)
    samples = kind.generate(p, float(fs))
    saturation = kind.intended_saturation(p) if kind.intended_saturation else np.empty(0, np.intp)
    frequency_field, frequency = kind.frequency(p, fs) if kind.frequency else ("frequency", None)
    explain = None
    if kind.explain is not None:
        def explain(side, values, index, limit):
            return kind.explain(p, side, values, index, limit, p.unit)
    warnings = validate_samples(
        samples,
        value_range,
        fs,
        instantaneous_frequency=frequency,
        frequency_field=frequency_field,
        intended_saturation=saturation,
        max_samples=max_samples,
        unit=p.unit,
        explain=explain,
        context=context,
    )
    samples.setflags(write=False)
    saturation.setflags(write=False)
    return DesignedSignal(kind.name, p, float(fs), samples, warnings, saturation)
