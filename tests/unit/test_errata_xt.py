"""XT errata 5–8 of PAPER-NOTES, each pinned in the reading the project implements."""

import numpy as np
import pytest
from scipy.signal import lfilter

from piezolab.control.imc_filter import imc_filter, printed_imc_filter, static_gain
from piezolab.plants import make_plant
from piezolab.signals import SignalValidationError, design, literal_xt_sweep, validate_samples

FS = 30000.0


def test_erratum_5_sweeps_are_instantaneous_frequency_down_chirps_and_the_printed_form_is_refused():
    sweep = design("swept_sine", {}, FS, value_range=(0.0, 10.0)).samples
    assert 1.09 < sweep.min() and sweep.max() < 7.11
    literal = literal_xt_sweep(fs=FS)
    with pytest.raises(SignalValidationError) as caught:
        validate_samples(literal.samples, (0.0, 10.0), FS, instantaneous_frequency=literal.frequency,
                         frequency_field="f_m")
    assert {"f_m", "samples"} <= set(caught.value.fields)
    reference = design("xt_reference", {}, FS).samples
    assert 9.99 < reference.min() and reference.max() < 40.01


@pytest.mark.parametrize("n", [1, 2, 3])
def test_erratum_6_the_imc_filter_has_unit_static_gain(n):
    b, a = imc_filter(0.355, n)
    assert static_gain(b, a) == pytest.approx(1.0, abs=1e-12)
    step = lfilter(b, a, np.ones(400))
    assert step[-1] == pytest.approx(1.0, abs=1e-9)
    printed = printed_imc_filter(0.355, n)
    if n == 1:
        assert static_gain(*printed) == pytest.approx(1.0)
    else:  # the printed form tracks a constant with a gain error
        assert abs(static_gain(*printed) - 1.0) > 0.3


def test_erratum_7_m_A_is_volts_per_sample_and_too_long_a_ramp_is_refused():
    u = design("degenerated", {}, FS, value_range=(0.0, 10.0)).samples
    assert np.diff(u).min() > 0.01 - 2 * 0.003 - 1e-12  # m_A = 10 mV per sample, m_f = 3 mV
    assert u.max() < 7.1 and len(u) == 700
    with pytest.raises(SignalValidationError) as caught:
        design("degenerated", {"n_samples": 1200}, FS, value_range=(0.0, 10.0))
    assert "n_samples" in caught.value.fields


def test_erratum_8_pulses_beyond_the_range_saturate_at_the_stage_and_are_counted():
    designed = design("xt_validation", {}, FS, value_range=(0.0, 10.0))
    assert designed.warnings and len(designed.intended_saturation) == 30
    plant = make_plant("xt-stage", seed=0)
    record = plant.run(np.column_stack([designed.samples, designed.samples]))
    applied = record.columns["x.applied"]
    assert applied.min() >= 0.0 and applied.max() <= 10.0
    outside = int(((designed.samples < 0.0) | (designed.samples > 10.0)).sum())
    assert record.saturated["x"] == outside > 0
