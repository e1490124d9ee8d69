"""Tests of piezolab.signals: the paper's corrected signals (XT eq. 5, 6, 21; errata 5, 7, 8)
pinned by examples, and the validation contract by properties."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pydantic import ValidationError

from piezolab import signals
from piezolab.signals import (
    SIGNAL_TYPES,
    XT_Y_SHIFT,
    DegeneratedParams,
    SignalValidationError,
    SweptSineParams,
    check_monotone_through,
    design,
    inverse_repeat_mseq,
    literal_xt_sweep,
    mseq,
    signal_schemas,
    validate_samples,
)

FS = 30000.0
STAGE_RANGE = (0.0, 10.0)  # V, the XT stage's input range
# The xt-stage L1 (PLANT.md): w1(k) = 0.6 w1(k−1) + 0.084 w1(k−2) + 0.245 u(k−1)
L1_B, L1_A = [0.0, 0.245], [1.0, -0.6, -0.084]
modest = settings(max_examples=50, deadline=None)


def rejected_fields(signal_type, params, fs=FS, **kwargs) -> list[str]:
    with pytest.raises(SignalValidationError) as caught:
        design(signal_type, params, fs, **kwargs)
    assert caught.value.errors, "a rejection must list at least one FieldError"
    return [error.field for error in caught.value.errors]


# --- M-sequences (XT eq. 6) -------------------------------------------------------------


@modest
@given(register_length=st.integers(2, 12), extra=st.integers(0, 3000))
def test_inverse_repeat_is_zero_mean_and_antisymmetric(register_length, extra):
    period = 2 * (2**register_length - 1)
    sequence = inverse_repeat_mseq(register_length)
    assert sequence.shape == (period,)
    assert set(np.unique(sequence)) <= {-1.0, 1.0}
    assert sequence.sum() == 0
    np.testing.assert_array_equal(sequence[period // 2 :], -sequence[: period // 2])
    # Longer requests continue the sequence periodically.
    longer = inverse_repeat_mseq(register_length, period + extra)
    np.testing.assert_array_equal(longer, np.resize(sequence, period + extra))


@pytest.mark.parametrize("register_length", range(3, 13))
def test_mseq_has_two_valued_periodic_autocorrelation(register_length):
    sequence = mseq(register_length)
    period = 2**register_length - 1
    assert sequence.shape == (period,)
    spectrum = np.fft.rfft(sequence)
    autocorrelation = np.rint(np.fft.irfft(spectrum * spectrum.conj(), period)).astype(int)
    assert autocorrelation[0] == period
    assert (autocorrelation[1:] == -1).all()


def test_inverse_repeat_is_mseq_xor_square_wave():
    sequence = mseq(5)
    square = np.where(np.arange(62) % 2 == 0, -1.0, 1.0)  # S(k) = k mod 2 as ±1 (0 → −1)
    # XOR of bits is the negated product of their ±1 images.
    np.testing.assert_array_equal(inverse_repeat_mseq(5), -np.tile(sequence, 2) * square)


@pytest.mark.parametrize("bad", [1, 33, 2.5, True])
def test_sequences_reject_bad_register_length(bad):
    with pytest.raises(ValueError, match="register_length"):
        mseq(bad)


# --- step 1: degenerated excitation (XT eq. 5–6, erratum 7) -----------------------------


def test_degenerated_defaults_rise_monotonically_through_stage_l1():
    u = signals.degenerated()
    assert u.shape == (700,)
    assert 0.0 <= u.min() and u.max() <= 7.1
    assert (np.diff(u) > 0).all()
    check = check_monotone_through(u, L1_B, L1_A)
    assert check.ok and check.first_violation is None
    np.testing.assert_allclose(check.w1[1], 0.245 * u[0])


def test_degenerated_formula():
    p = DegeneratedParams()
    k = np.arange(p.n_samples)
    expected = p.m_f + p.m_A * k + p.m_f * inverse_repeat_mseq(8, 700)
    np.testing.assert_array_equal(signals.degenerated(p), expected)


def test_check_monotone_through_reports_first_drop():
    u = np.array([0.0, 1.0, 2.0, 1.0, 3.0, 4.0])
    check = check_monotone_through(u, [1.0], [1.0])  # identity "L1"
    assert not check.ok and check.first_violation == 3
    # A too-shallow ramp under the M-sequence zig-zags, and so does w1.
    zigzag = 0.003 + 0.001 * np.arange(510) + 0.003 * inverse_repeat_mseq(8)
    assert not check_monotone_through(zigzag, L1_B, L1_A).ok


@pytest.mark.parametrize("m_A", [0.006, 0.005, 0.001])
def test_degenerated_rejects_ramp_not_steeper_than_two_m_f(m_A):
    with pytest.raises(SignalValidationError) as caught:
        design("degenerated", {"m_A": m_A, "m_f": 0.003})
    (error,) = caught.value.errors
    assert error.field == "m_A"
    assert "m_f" in error.message and "0.006" in error.message and f"{m_A:g}" in error.message
    assert error.limit == pytest.approx(0.006)
    with pytest.raises(ValidationError):  # the model itself refuses it too
        DegeneratedParams(m_A=m_A)


def test_degenerated_too_long_for_stage_names_n_samples_and_the_length_that_fits():
    with pytest.raises(SignalValidationError) as caught:
        design("degenerated", {"n_samples": 1500}, value_range=STAGE_RANGE)
    (error,) = caught.value.errors
    assert error.field == "n_samples"
    assert "at most 1000 samples fit" in error.message and "10 V" in error.message
    assert error.limit == 1000
    design("degenerated", {"n_samples": 1000}, value_range=STAGE_RANGE)
    too_long = {"n_samples": 1001}
    assert rejected_fields("degenerated", too_long, value_range=STAGE_RANGE) == ["n_samples"]


# --- step 2: swept sine (XT eq. 21, erratum 5) ------------------------------------------


@modest
@given(
    f0=st.floats(1.0, 20000.0),
    beta=st.one_of(st.just(0.0), st.floats(1e-9, 0.01)),
    fs=st.sampled_from([10000.0, 30000.0, 96000.0]),
    start=st.integers(0, 500),
)
def test_sweep_phase_derivative_is_the_instantaneous_frequency(f0, beta, fs, start):
    n = 2000
    phase = signals._sweep_phase(f0, beta, n, fs, start=start)
    k = np.arange(start, start + n - 1)
    # Differencing a large accumulated phase loses digits: allow its rounding, no more.
    rounding = 1e-12 * max(1.0, float(np.abs(phase).max()))
    np.testing.assert_allclose(
        np.diff(phase), 2 * np.pi * f0 * np.exp(-beta * k) / fs, rtol=1e-9, atol=rounding
    )
    if start == 0:
        assert phase[0] == 0.0


def test_swept_sine_defaults_sweep_800_to_73_hz_within_1v1_to_7v1():
    p = SweptSineParams()
    u = design("swept_sine", p, FS, value_range=STAGE_RANGE).samples
    assert u.shape == (4000,)
    assert 1.1 <= u.min() < 1.11 and 7.0 < u.max() <= 7.1
    frequency = np.diff(signals._sweep_phase(p.f_m, p.beta, 4000, FS)) * FS / (2 * np.pi)
    assert frequency[0] == pytest.approx(800.0)
    assert frequency[-1] == pytest.approx(73.0, abs=1.0)
    assert (np.diff(frequency) < 0).all()  # a monotone down-chirp, never reversing


@modest
@given(
    A_m=st.floats(0, 5), f_m=st.floats(1, 5000), alpha=st.floats(0, 0.01), beta=st.floats(0, 0.01),
    phi=st.floats(-math.pi, math.pi), offset=st.floats(-1, 5), n_samples=st.integers(1, 3000),
)
def test_swept_sine_stays_between_offset_and_offset_plus_twice_amplitude(**params):
    u = signals.swept_sine(params)
    assert u.min() >= params["offset"]
    assert u.max() <= params["offset"] + 2 * params["A_m"] + 1e-12


def test_swept_sine_at_or_above_nyquist_names_f_m():
    assert rejected_fields("swept_sine", {"f_m": 15000.0}) == ["f_m"]
    assert rejected_fields("swept_sine", {"f_m": 6000.0}, fs=10000.0) == ["f_m"]
    with pytest.raises(SignalValidationError, match=r"fs/2 = 15000 Hz"):
        design("swept_sine", {"f_m": 20000.0})
    design("swept_sine", {"f_m": 14999.0}, value_range=STAGE_RANGE)


def test_literal_printed_sweep_is_rejected_and_corrected_one_passes():
    printed = literal_xt_sweep(3.0, 800.0, -0.0003, -0.0006, 0.0, 1.1, 4000)
    with pytest.raises(SignalValidationError) as caught:
        validate_samples(
            printed.samples, STAGE_RANGE, FS,
            instantaneous_frequency=printed.frequency, frequency_field="f_m",
        )
    by_field = {error.field: error for error in caught.value.errors}
    assert set(by_field) == {"f_m", "samples"}
    assert printed.samples.max() > 20.0  # grows past the range (negative α)
    assert by_field["samples"].limit == 10.0
    assert printed.frequency.min() > FS / 2  # aliases from the first sample
    corrected = design("swept_sine", {}, FS, value_range=STAGE_RANGE)
    assert corrected.warnings == ()


# --- validation input u_v (errata 5, 8) -------------------------------------------------


def test_xt_validation_defaults_pulses_and_warning():
    designed = design("xt_validation", {}, FS, value_range=STAGE_RANGE)
    base = signals.xt_validation({"n_pulses": 0})
    assert 1.1 <= base.min() < 1.11 and 6.0 < base.max() <= 6.1
    added = designed.samples - base
    pulse = np.flatnonzero(added)
    np.testing.assert_array_equal(pulse, designed.intended_saturation)
    assert pulse.size == 30
    starts = pulse[::3]
    np.testing.assert_array_equal(pulse.reshape(10, 3), starts[:, None] + np.arange(3))
    np.testing.assert_array_equal(starts // 500, np.arange(10))  # one per segment
    assert ((starts + 2) // 500 == starts // 500).all()  # wholly inside it
    np.testing.assert_allclose(np.sort(added[starts]), [-10.0] * 5 + [10.0] * 5)
    (warning,) = designed.warnings
    assert "30 samples" in warning and "saturate" in warning
    # Outside the pulses every sample is in range.
    outside = np.delete(designed.samples, designed.intended_saturation)
    assert outside.min() >= 0 and outside.max() <= 10


def test_xt_validation_frequency_falls_300_to_67_hz():
    frequency = np.diff(signals._sweep_phase(300.0, 0.0003, 5000, FS)) * FS / (2 * np.pi)
    assert frequency[0] == pytest.approx(300.0) and frequency[-1] == pytest.approx(67.0, abs=1.0)


def test_xt_validation_rejects_pulses_that_do_not_fit():
    assert rejected_fields("xt_validation", {"n_samples": 20, "n_pulses": 10}) == ["n_pulses"]


def test_seeded_signals_are_deterministic():
    for signal_type in ("xt_validation", "multisine"):
        first = design(signal_type, {"seed": 7}).samples
        np.testing.assert_array_equal(first, design(signal_type, {"seed": 7}).samples)
        assert not np.array_equal(first, design(signal_type, {"seed": 8}).samples)


# --- tracking reference (erratum 5) -----------------------------------------------------


def test_xt_reference_defaults_and_y_shift():
    designed = design("xt_reference", {}, FS, value_range=(0.0, 50.0))
    r = designed.samples
    assert designed.quantity == "reference" and designed.unit == "µm"
    assert 10.0 <= r.min() < 10.01 and 39.99 < r.max() <= 40.0
    frequency = np.diff(signals._sweep_phase(150.0, 0.001, 5000, FS)) * FS / (2 * np.pi)
    assert frequency[-1] == pytest.approx(1.0, abs=0.05)
    assert XT_Y_SHIFT == 79
    y = signals.xt_reference({"shift": XT_Y_SHIFT})
    longer = signals.xt_reference({"n_samples": 5000 + XT_Y_SHIFT})
    np.testing.assert_allclose(y, longer[XT_Y_SHIFT:], rtol=0, atol=1e-9)
    # The Y reference starts near r's first peak.
    assert abs(int(np.argmax(r[:150])) - XT_Y_SHIFT) <= 3
    assert y[0] > 39.9


# --- general-purpose signals ------------------------------------------------------------


def test_step_sine_multisine_prbs():
    np.testing.assert_array_equal(signals.step({"step_at": 2, "n_samples": 4}), [0, 0, 1, 1])
    s = signals.sine({"amplitude": 2.0, "frequency": 7500.0, "offset": 3.0, "n_samples": 5})
    np.testing.assert_allclose(s, [3, 5, 3, 1, 3], atol=1e-12)
    m = signals.multisine({"amplitude": 1.5, "offset": 4.0})
    assert np.max(np.abs(m - 4.0)) == pytest.approx(1.5)
    p = signals.prbs(
        {"low": 0.5, "high": 2.5, "register_length": 4, "samples_per_bit": 3, "n_samples": 45}
    )
    np.testing.assert_array_equal(p, np.repeat(np.where(mseq(4) > 0, 2.5, 0.5), 3))
    assert rejected_fields("step", {"step_at": 1000, "n_samples": 1000}) == ["step_at"]
    assert rejected_fields("multisine", {"f_min": 100.0, "f_max": 50.0}) == ["f_max"]
    assert rejected_fields("prbs", {"low": 3.0, "high": 3.0}) == ["high"]


def test_range_violations_name_the_driving_field():
    assert rejected_fields("swept_sine", {"A_m": 5.0}, value_range=STAGE_RANGE) == ["A_m"]
    assert rejected_fields("swept_sine", {"offset": -0.5}, value_range=STAGE_RANGE) == ["offset"]
    assert rejected_fields("sine", {"amplitude": 3.0}, value_range=STAGE_RANGE) == ["amplitude"]
    assert rejected_fields("step", {"final": 12.0}, value_range=STAGE_RANGE) == ["final"]
    assert rejected_fields("prbs", {"low": -1.0}, value_range=STAGE_RANGE) == ["low"]
    high_offset = {"offset_um": 40.0}
    assert rejected_fields("xt_reference", high_offset, value_range=(0, 50)) == ["amplitude_um"]
    with pytest.raises(SignalValidationError, match=r"final = 12 V.*maximum 10 V"):
        design("step", {"final": 12.0}, value_range=STAGE_RANGE)


# --- the validation contract ------------------------------------------------------------

angles = st.floats(-math.pi, math.pi)
seeds = st.integers(0, 2**16)
PARAM_STRATEGIES = {
    "degenerated": st.builds(
        lambda m_f, ratio, r, n: {
            "m_f": m_f, "m_A": m_f * ratio, "register_length": r, "n_samples": n
        },
        st.floats(1e-4, 0.01), st.floats(2.01, 10.0), st.integers(2, 12), st.integers(1, 3000),
    ),
    "swept_sine": st.fixed_dictionaries({
        "A_m": st.floats(0, 5), "f_m": st.floats(1, 20000), "alpha": st.floats(0, 0.01),
        "beta": st.floats(0, 0.01), "phi": angles, "offset": st.floats(-1, 5),
        "n_samples": st.integers(1, 5000),
    }),
    "xt_validation": st.fixed_dictionaries({
        "A": st.floats(0, 5), "f": st.floats(1, 20000), "alpha": st.floats(0, 0.01),
        "beta": st.floats(0, 0.01), "offset": st.floats(0, 5), "n_samples": st.integers(100, 6000),
        "pulse_amplitude": st.floats(0, 12), "pulse_width": st.integers(1, 5),
        "n_pulses": st.integers(0, 10), "seed": seeds,
    }),
    "xt_reference": st.fixed_dictionaries({
        "amplitude_um": st.floats(0, 25), "f": st.floats(1, 20000), "beta": st.floats(0, 0.01),
        "phase": angles, "offset_um": st.floats(0, 20), "n_samples": st.integers(1, 5000),
        "shift": st.integers(0, 200),
    }),
    "step": st.fixed_dictionaries({
        "initial": st.floats(-2, 12), "final": st.floats(-2, 12),
        "step_at": st.integers(0, 999), "n_samples": st.just(1000),
    }),
    "sine": st.fixed_dictionaries({
        "amplitude": st.floats(0, 6), "frequency": st.floats(1, 20000), "offset": st.floats(-1, 8),
        "phase": angles, "n_samples": st.integers(1, 3000),
    }),
    "multisine": st.builds(
        lambda f_min, ratio, **rest: {"f_min": f_min, "f_max": f_min * ratio, **rest},
        st.floats(1, 2000), st.floats(1.01, 50), n_tones=st.integers(1, 30),
        amplitude=st.floats(0, 6), offset=st.floats(-1, 8), seed=seeds,
        n_samples=st.integers(1, 3000),
    ),
    "prbs": st.builds(
        lambda low, gap, **rest: {"low": low, "high": low + gap, **rest},
        st.floats(-1, 6), st.floats(0.01, 8), register_length=st.integers(2, 12),
        samples_per_bit=st.integers(1, 5), n_samples=st.integers(1, 3000),
    ),
}


def expected_peak_frequency(signal_type: str, p: dict) -> float:
    """Largest instantaneous frequency (Hz), computed independently of the module."""
    if signal_type == "swept_sine":
        return p["f_m"]
    if signal_type == "xt_validation":
        return p["f"]
    if signal_type == "xt_reference":
        return p["f"] * math.exp(-p["beta"] * p["shift"])
    if signal_type == "sine":
        return p["frequency"]
    if signal_type == "multisine":
        return p["f_max"] if p["n_tones"] > 1 else p["f_min"]
    return 0.0


def test_every_signal_type_has_a_strategy_and_valid_defaults():
    assert set(PARAM_STRATEGIES) == set(SIGNAL_TYPES)
    for name, kind in SIGNAL_TYPES.items():
        value_range = (0.0, 50.0) if kind.quantity == "reference" else STAGE_RANGE
        designed = design(name, None, FS, value_range=value_range)
        assert designed.samples.dtype == np.float64 and designed.type == name
        assert not designed.samples.flags.writeable
        np.testing.assert_array_equal(designed.samples, kind.generate(kind.params_model(), FS))


@pytest.mark.parametrize("signal_type", sorted(PARAM_STRATEGIES))
@modest
@given(data=st.data(), fs=st.sampled_from([10000.0, 30000.0]))
def test_accepted_iff_inside_range_and_below_nyquist(signal_type, data, fs):
    params = data.draw(PARAM_STRATEGIES[signal_type], label="params")
    kind = SIGNAL_TYPES[signal_type]
    if kind.quantity == "reference":
        low, high = data.draw(st.floats(0, 10)), data.draw(st.floats(40, 60))
    else:
        low, high = data.draw(st.floats(-1, 1)), data.draw(st.floats(8, 12))
    model = kind.params_model(**params)
    samples = kind.generate(model, fs)
    allowed = np.zeros(samples.size, bool)
    if signal_type == "xt_validation":
        allowed[signals._pulse_indices(model)] = True
    in_range = bool(((samples >= low) & (samples <= high) | allowed).all())
    below_nyquist = expected_peak_frequency(signal_type, params) < fs / 2
    try:
        designed = design(signal_type, params, fs, value_range=(low, high))
    except SignalValidationError as error:
        assert not (in_range and below_nyquist), str(error)
        known = set(kind.params_model.model_fields) | {"samples"}
        assert set(error.fields) <= known
        return
    assert in_range and below_nyquist
    outside = np.ones(samples.size, bool)
    outside[designed.intended_saturation] = False
    kept = designed.samples[outside]
    assert kept.size == 0 or (low <= kept.min() and kept.max() <= high)


# --- rejections of the input itself -----------------------------------------------------


def test_n_samples_above_max_samples():
    (error,) = pytest.raises(
        SignalValidationError, design, "sine", {"n_samples": 101}, max_samples=100
    ).value.errors
    assert error.field == "n_samples" and "101" in error.message and error.limit == 100


@pytest.mark.parametrize("bad", [float("nan"), float("inf"), "-inf", "nan"])
def test_non_finite_parameter_names_the_field(bad):
    assert rejected_fields("swept_sine", {"A_m": bad}) == ["A_m"]
    assert rejected_fields("xt_reference", {"offset_um": bad}) == ["offset_um"]


def test_unknown_and_mistyped_parameters():
    with pytest.raises(SignalValidationError) as caught:
        design("swept_sine", {"A_mm": 3.0, "n_samples": "many", "f_m": True})
    assert set(caught.value.fields) == {"A_mm", "n_samples", "f_m"}
    text = str(caught.value)
    assert all(name in text for name in ("A_mm", "n_samples", "f_m", "'many'"))
    assert "A_m" in next(e.message for e in caught.value.errors if e.field == "A_mm")
    assert rejected_fields("sine", {"n_samples": 10.5}) == ["n_samples"]
    assert rejected_fields("sine", SweptSineParams()) == ["params"]


def test_unknown_type_lists_known_ones():
    with pytest.raises(SignalValidationError) as caught:
        design("chirp", {})
    (error,) = caught.value.errors
    assert error.field == "type" and "'chirp'" in error.message
    assert all(name in error.message for name in SIGNAL_TYPES)


@pytest.mark.parametrize("fs", [0.0, -1.0, float("nan"), float("inf")])
def test_bad_sample_rate(fs):
    assert rejected_fields("sine", {}, fs=fs) == ["fs"]


def test_models_are_frozen_and_documented():
    with pytest.raises(ValidationError):
        SweptSineParams().A_m = 4.0  # type: ignore[misc]
    schemas = signal_schemas()
    assert set(schemas) == set(SIGNAL_TYPES)
    for name, schema in schemas.items():
        assert schema["x-quantity"] in ("command", "reference")
        assert schema["additionalProperties"] is False
        for field, spec in schema["properties"].items():
            assert spec.get("description"), f"{name}.{field} has no description"
            assert spec["title"] == field


def test_validate_samples_for_uploaded_waveforms():
    assert validate_samples(np.linspace(0, 10, 50), STAGE_RANGE, FS) == ()
    with pytest.raises(SignalValidationError) as caught:
        validate_samples(np.array([1.0, np.nan, 11.0, -1.0]), STAGE_RANGE, FS)
    assert caught.value.fields == ["samples", "samples", "samples"]
    assert "11 V" in str(caught.value) and "-1 V" in str(caught.value)
    with pytest.raises(SignalValidationError, match="n_samples"):
        validate_samples(np.zeros(11), STAGE_RANGE, FS, max_samples=10)
    with pytest.raises(SignalValidationError, match="1-D"):
        validate_samples(np.zeros((2, 2)), STAGE_RANGE, FS)
