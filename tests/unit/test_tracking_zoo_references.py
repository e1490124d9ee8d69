"""The zoo tracking comparison's references and scoring (benchmarks/tracking_zoo.py; issue 11, item 4)."""

from __future__ import annotations

import numpy as np
import pytest

from benchmarks.tracking_zoo import STEP_BAND_UM, references, reference_metrics, track, triangular_raster
from piezolab.control.imc_tuning import with_l2_gain
from piezolab.control.pid import PID
from piezolab.control.tracking import run_tracking
from piezolab.models.hysteresis_models import BoucWenHysteresis
from piezolab.models.lti import LTIModel
from piezolab.models.sandwich import SandwichModel
from piezolab.plants import make_plant, zoo_members

FS = 30000.0


@pytest.mark.parametrize("line_hz", [10.0, 100.0, 37.0])
def test_the_raster_is_a_triangle_with_c1_rounded_turnarounds_inside_its_vertices(line_hz):
    r, linear = triangular_raster(5.0, 25.0, line_hz, 3, FS)
    period = FS / line_hz
    assert len(r) == int(round(3 * period)) + 1
    assert r.min() >= 5.0 and r.max() <= 25.0
    slope = np.diff(r) * FS
    v = 2 * 20.0 * line_hz
    # on the linear parts the slope is ±v; the rounding joins them without a jump in slope
    both = linear[1:] & linear[:-1]
    assert np.allclose(np.abs(slope[both]), v, rtol=1e-9)
    assert np.max(np.abs(np.diff(slope))) <= 2 * v / (0.05 / line_hz * FS) * 1.01
    # each turnaround is rounded over 5 % of the period: two per period, 10 % of the samples
    assert abs((~linear).mean() - 0.10) < 0.005


def test_the_raster_refuses_what_it_cannot_draw():
    with pytest.raises(ValueError, match="round_fraction"):
        triangular_raster(5.0, 25.0, 10.0, 2, FS, round_fraction=0.6)
    with pytest.raises(ValueError, match="high > low"):
        triangular_raster(5.0, 5.0, 10.0, 2, FS)


@pytest.mark.parametrize("plant", ["xt-stage", *zoo_members()])
def test_every_reference_stays_inside_the_rated_stroke_or_says_why_it_is_not_run(plant):
    low, high = make_plant(plant).output_range
    for name, spec in references((low, high)).items():
        if spec["r"] is None:
            assert "rated stroke" in spec["skipped"], name
            continue
        r = spec["r"]
        assert np.all(np.isfinite(r)), name
        assert low <= r.min() and r.max() <= high, (name, r.min(), r.max(), low, high)
        assert low <= r[0] - spec["offset"], name  # pre-positioning target inside the stroke too


def test_a_step_is_scored_on_overshoot_and_settles_on_the_noise_free_reading():
    spec = references((0.0, 40.0))["step_10um"]
    r = spec["r"]
    at = spec["at"]
    true = r.copy()
    true[at:] = r[-1] + 0.5 * np.exp(-np.arange(len(r) - at) / 30.0)  # overshoot 0.5 µm, decays in 1 ms
    measured = true + 0.02 * np.sin(np.arange(len(r)))  # noise larger than the ±10 nm band
    m = reference_metrics(spec, r, measured, true, FS)
    assert m["max_err_um"] == pytest.approx(0.5, abs=1e-9)  # of the noise-free reading
    expected = (np.flatnonzero(np.abs(true[at:] - r[at:]) > STEP_BAND_UM)[-1] + 1) / FS * 1e3
    assert m["settle_ms"] == pytest.approx(expected)


def test_a_tracking_record_of_a_zoo_plant_carries_its_sensors_noise_free_reading():
    plant = make_plant("zoo-offset", seed=3)
    ref = np.full(600, 30.0)
    record = run_tracking(plant, {"x": PID(kp=0.0, ki=0.002)}, {"x": ref}, initial_offset_um=None)
    noise = record.columns["x.measured"] - record.columns["x.true"]
    assert 0 < np.std(noise) < 0.02  # the sensor's noise and ADC step, no more
    # the true reading is the sensor's (gain and offset included), not the displacement
    assert np.max(np.abs(record.columns["x.true"] - record.columns["x.position"])) > 1.0


def test_a_models_gain_is_scaled_at_l2_and_nothing_else_changes():
    model = SandwichModel(LTIModel((0.0, 1.0)), BoucWenHysteresis(alpha=0.3, beta=0.01, gamma=0.01, d=1.5),
                          LTIModel((0.2, 0.1), (1.0, -0.5)), offset=2.0)
    u = 5 + 4 * np.sin(np.linspace(0, 20, 800))
    scaled = with_l2_gain(model, 1.1)
    assert np.allclose(scaled.simulate(u) - 2.0, 1.1 * (model.simulate(u) - 2.0))
    assert scaled.l1 == model.l1 and scaled.l2.a == model.l2.a


def test_track_runs_a_controller_on_a_fresh_zoo_plant_and_scores_it():
    plant = "zoo-creep"
    spec = references(make_plant(plant).output_range)["step_1um"]
    m = track(plant, 0, PID(kp=0.02, ki=0.05, kd=0.0), spec)
    assert set(m) == {"max_err_um", "rms_err_um", "settle_ms"}
    assert m["rms_err_um"] > 0
