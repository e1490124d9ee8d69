"""Signal generators: pure functions ``name(params, fs) -> ndarray`` of float64 samples.

Private helper of :mod:`piezolab.signals` (which validates, registers and re-exports
them); import the public names from there. Each generator trusts its parameter model
and checks nothing else: range, Nyquist and length are :func:`piezolab.signals.design`'s.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, NamedTuple

import numpy as np
from pydantic import ValidationError
from scipy.signal import lfilter, max_len_seq

from piezolab._mseq import _bits_to_plus_minus_one, inverse_repeat_mseq
from piezolab._signal_checks import FieldError, SignalValidationError, field_errors_from_pydantic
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

#: The XT stage's sample rate (Hz).
DEFAULT_FS = 30000.0
#: XT §5: the Y-axis reference is r(k + 79), which starts near r's first peak (erratum 5).
XT_Y_SHIFT = 79


def _coerce(model: type[SignalParams], params: SignalParams | Mapping[str, Any] | None):
    """Defaults for None, the model itself as given, a mapping validated into the model."""
    if params is None:
        return model()
    if isinstance(params, model):
        return params
    if isinstance(params, SignalParams):
        raise SignalValidationError(
            [FieldError("params", f"expected {model.__name__}, got {type(params).__name__}")]
        )
    if not isinstance(params, Mapping):
        raise SignalValidationError(
            [FieldError("params", f"expected a mapping or {model.__name__}, got {params!r}")]
        )
    try:
        return model.model_validate(dict(params))
    except ValidationError as error:
        errors = field_errors_from_pydantic(error, list(model.model_fields))
        raise SignalValidationError(errors, model.__name__) from None


# --- chirps (XT eq. 21, erratum 5) ------------------------------------------------------


def _sweep_phase(f0: float, beta: float, n: int, fs: float, *, start: int = 0) -> np.ndarray:
    """Phase ``φ(k) = 2π·Ts·Σ_{j<k} f0·e^(−βj)`` (rad) for ``k = start .. start+n−1``.

    Its discrete derivative ``φ(k+1) − φ(k) = 2π·f0·e^(−βk)/fs`` is the instantaneous
    frequency ``f0·e^(−βk)`` Hz (erratum 5). Kept apart, like scipy's ``_chirp_phase``,
    so a test can check exactly that.
    """
    k = np.arange(start, start + n, dtype=np.float64)
    # Closed form of the geometric sum; expm1 keeps it exact for tiny β.
    sample_sum = k if beta == 0 else np.expm1(-beta * k) / np.expm1(-beta)
    return 2.0 * np.pi * f0 / fs * sample_sum


def _sweep_frequency(f0: float, beta: float, n: int, *, start: int = 0) -> np.ndarray:
    """Instantaneous frequency ``f0·e^(−βk)`` (Hz) of :func:`_sweep_phase`."""
    return f0 * np.exp(-beta * np.arange(start, start + n, dtype=np.float64))


def _decaying_chirp(amplitude, alpha, f0, beta, phi, offset, n, fs, *, start=0) -> np.ndarray:
    k = np.arange(start, start + n, dtype=np.float64)
    phase = _sweep_phase(f0, beta, n, fs, start=start)
    return amplitude * np.exp(-alpha * k) * (np.sin(phase + phi) + 1.0) + offset


def swept_sine(
    params: SweptSineParams | Mapping | None = None, fs: float = DEFAULT_FS
) -> np.ndarray:
    """Step-2 full-range excitation (XT eq. 21, erratum 5), in V.

    .. math:: u_2(k) = A_m e^{-\\alpha k}\\,[\\sin(\\varphi_k + \\varphi) + 1] + \\gamma,
              \\qquad \\varphi_k = 2\\pi T_s \\sum_{j<k} f_m e^{-\\beta j}

    α, β are decays per sample (the paper prints them negative). With the defaults
    the frequency falls from 800 to ~73 Hz over 4000 samples and u2 stays in 1.1–7.1 V.
    """
    p = _coerce(SweptSineParams, params)
    return _decaying_chirp(p.A_m, p.alpha, p.f_m, p.beta, p.phi, p.offset, p.n_samples, fs)


def _pulses(p: XtValidationParams) -> tuple[np.ndarray, np.ndarray]:
    """Start sample and sign of each pulse: one per segment, seeded (erratum 8)."""
    if p.n_pulses == 0:
        return np.empty(0, np.intp), np.empty(0)
    segment = p.n_samples // p.n_pulses
    rng = np.random.default_rng(p.seed)
    # The whole pulse stays inside its segment, so pulses never overlap.
    within = rng.integers(0, segment - p.pulse_width + 1, p.n_pulses)
    starts = np.arange(p.n_pulses) * segment + within
    # Half of each sign (an odd count gives the extra pulse to the negative side), in a
    # seeded order, so the pulses add no net offset to the validation data.
    positive = p.n_pulses // 2
    signs = rng.permutation(np.r_[np.ones(positive), -np.ones(p.n_pulses - positive)])
    return starts.astype(np.intp), signs


def _pulse_indices(p: XtValidationParams) -> np.ndarray:
    starts, _signs = _pulses(p)
    return (starts[:, None] + np.arange(p.pulse_width)).ravel()


def xt_validation(
    params: XtValidationParams | Mapping | None = None, fs: float = DEFAULT_FS
) -> np.ndarray:
    """Validation input u_v of XT §5 (errata 5, 8), in V.

    .. math:: u_v(k) = A e^{-\\alpha k}[\\sin\\varphi(k) + 1] + \\text{offset} + p(k)

    with φ(k) as in :func:`swept_sine` (300 → ~67 Hz, 1.1–6.1 V by default) and p(k)
    ``n_pulses`` pulses of ``±pulse_amplitude`` for ``pulse_width`` samples, one at a
    seeded position in each of ``n_pulses`` equal segments, half of each sign in a seeded
    order (``np.random.default_rng(seed)``). The pulses leave 0–10 V on purpose: the
    stage clamps and counts them, so :func:`~piezolab.signals.design` lists them in
    ``intended_saturation`` and warns instead of rejecting.
    """
    p = _coerce(XtValidationParams, params)
    u = _decaying_chirp(p.A, p.alpha, p.f, p.beta, 0.0, p.offset, p.n_samples, fs)
    starts, signs = _pulses(p)
    for start, sign in zip(starts, signs):
        u[start : start + p.pulse_width] += sign * p.pulse_amplitude
    return u


def xt_reference(
    params: XtReferenceParams | Mapping | None = None, fs: float = DEFAULT_FS
) -> np.ndarray:
    """Tracking reference of XT §5 (erratum 5), in µm.

    .. math:: r(k) = A[\\sin(\\varphi(k) + \\text{phase}) + 1] + \\text{offset},
              \\qquad r_\\text{shifted}(k) = r(k + \\text{shift})

    φ(k) has instantaneous frequency ``f·e^(−βk)`` Hz (150 → ~1 Hz over 5000 samples);
    defaults stay within 10–40 µm. The Y axis uses ``shift = XT_Y_SHIFT`` (79).
    """
    p = _coerce(XtReferenceParams, params)
    return _decaying_chirp(
        p.amplitude_um, 0.0, p.f, p.beta, p.phase, p.offset_um, p.n_samples, fs, start=p.shift
    )


class LiteralSweep(NamedTuple):
    """Samples and instantaneous frequency (Hz) of the sweep as printed."""

    samples: np.ndarray
    frequency: np.ndarray


def literal_xt_sweep(
    A_m: float = 3.0,
    f_m: float = 800.0,
    alpha: float = -0.0003,
    beta: float = -0.0006,
    phi: float = 0.0,
    offset: float = 1.1,
    n_samples: int = 4000,
    *,
    fs: float = DEFAULT_FS,
) -> LiteralSweep:
    """XT eq. 21 exactly as printed -- only to show why validation rejects it (erratum 5).

    .. math:: u(k) = A_m e^{-\\alpha k}[\\sin(2\\pi f_m e^{-\\beta k} k + \\varphi) + 1] + \\gamma

    with k in samples inside the sine and the paper's negative α, β, so the amplitude
    grows past 10 V, and the instantaneous frequency ``fs·f_m e^(−βk)(1 − βk)`` Hz (the
    derivative of the printed phase) is far above Nyquist from the first sample. Pass
    ``frequency`` to :func:`validate_samples` to see both rejections. Use
    :func:`swept_sine` for the corrected form.
    """
    k = np.arange(n_samples, dtype=np.float64)
    printed_phase = 2 * np.pi * f_m * np.exp(-beta * k) * k + phi
    samples = A_m * np.exp(-alpha * k) * (np.sin(printed_phase) + 1) + offset
    cycles_per_sample = f_m * np.exp(-beta * k) * (1.0 - beta * k)
    return LiteralSweep(samples, cycles_per_sample * fs)


# --- step 1: degenerated excitation (XT eq. 5–6, erratum 7) -----------------------------


def degenerated(
    params: DegeneratedParams | Mapping | None = None, fs: float = DEFAULT_FS
) -> np.ndarray:
    """Degenerated excitation of identification step 1 (XT eq. 5–6, erratum 7), in V.

    .. math:: u(k) = m_f + m_A k + m_f\\,n(k)

    n(k) is the ±1 inverse-repeat M-sequence (:func:`inverse_repeat_mseq`), continued
    periodically. Since one step of n changes u by at most 2·m_f, ``m_A > 2·m_f`` makes u
    rise monotonically, and the m_f offset keeps u ≥ 0. Defaults: 700 samples, up to 7 V.
    The signal is defined per sample; ``fs`` is accepted for a uniform signature.
    """
    p = _coerce(DegeneratedParams, params)
    k = np.arange(p.n_samples, dtype=np.float64)
    return p.m_f + p.m_A * k + p.m_f * inverse_repeat_mseq(p.register_length, p.n_samples)


@dataclass(frozen=True, eq=False)
class MonotoneCheck:
    """Result of :func:`check_monotone_through`.

    ok: w1 is non-decreasing; first_violation: first sample k with w1(k) < w1(k−1), or
    None; w1: the simulated L1 output.
    """

    ok: bool
    first_violation: int | None
    w1: np.ndarray


def check_monotone_through(u: np.ndarray, b, a, *, tolerance: float = 0.0) -> MonotoneCheck:
    """Check that L1's output ``w1 = lfilter(b, a, u)`` never decreases.

    The degenerated excitation must keep the hysteresis H on its initial rising branch,
    and H sees w1, not u: the monotone rise must survive L1's dynamics (PAPER-NOTES,
    XT step 1). ``tolerance`` (in w1's units) lets through drops no larger than it.
    """
    w1 = lfilter(b, a, np.asarray(u, dtype=np.float64))
    drops = np.flatnonzero(np.diff(w1) < -tolerance)
    first = int(drops[0]) + 1 if drops.size else None
    return MonotoneCheck(first is None, first, w1)


# --- general-purpose signals ------------------------------------------------------------


def step(params: StepParams | Mapping | None = None, fs: float = DEFAULT_FS) -> np.ndarray:
    """``initial`` for k < step_at, ``final`` from then on (V)."""
    p = _coerce(StepParams, params)
    return np.where(np.arange(p.n_samples) < p.step_at, p.initial, p.final).astype(np.float64)


def sine(params: SineParams | Mapping | None = None, fs: float = DEFAULT_FS) -> np.ndarray:
    """``offset + amplitude·sin(2π·frequency·k/fs + phase)`` (V)."""
    p = _coerce(SineParams, params)
    k = np.arange(p.n_samples, dtype=np.float64)
    return p.offset + p.amplitude * np.sin(2 * np.pi * p.frequency / fs * k + p.phase)


def _multisine_tones(p: MultisineParams) -> np.ndarray:
    return np.geomspace(p.f_min, p.f_max, p.n_tones)


def multisine(
    params: MultisineParams | Mapping | None = None, fs: float = DEFAULT_FS
) -> np.ndarray:
    """Random-phase multisine, scaled so that ``max |u − offset| = amplitude`` (V).

    .. math:: u(k) = \\text{offset} + \\frac{\\text{amplitude}}{\\max_k|x(k)|}\\,x(k),
              \\qquad x(k) = \\sum_i \\sin(2\\pi f_i k/f_s + \\theta_i)

    Tones f_i log-spaced from f_min to f_max; phases θ_i uniform on [0, 2π) from ``seed``.
    """
    p = _coerce(MultisineParams, params)
    phases = np.random.default_rng(p.seed).uniform(0.0, 2 * np.pi, p.n_tones)
    k = np.arange(p.n_samples, dtype=np.float64)
    x = np.zeros(p.n_samples)
    # One tone at a time: a (tones × samples) matrix would not fit for long records.
    for tone, phase in zip(_multisine_tones(p), phases):
        x += np.sin(2 * np.pi * tone / fs * k + phase)
    peak = np.max(np.abs(x))
    return p.offset + (p.amplitude / peak * x if peak > 0 else x)


def prbs(params: PrbsParams | Mapping | None = None, fs: float = DEFAULT_FS) -> np.ndarray:
    """Two-level PRBS: the M-sequence's ±1 mapped to high/low, each held ``samples_per_bit``."""
    p = _coerce(PrbsParams, params)
    n_bits = -(-p.n_samples // p.samples_per_bit)
    bits, _state = max_len_seq(p.register_length, length=n_bits)
    levels = np.where(_bits_to_plus_minus_one(bits) > 0, p.high, p.low)
    return np.repeat(levels, p.samples_per_bit)[: p.n_samples]
