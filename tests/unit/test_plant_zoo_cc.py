"""The cc zoo (piezolab.plants.cc_zoo): LuGre actuators beside cc-actuator."""

from __future__ import annotations

import numpy as np
import pytest

from piezolab.plants import PLANTS, CCActuator, cc_zoo_members, make_plant, noise_floor_um, quantise_dac
from piezolab.plants.cc_zoo import CC_ZOO_SETS, CCZooActuator
from piezolab.plants.cc_actuator import CC_PARAMETERS
from piezolab.signals import design

FS = 30000
MEMBERS = cc_zoo_members()


def steps(n_hold: int = 6000) -> np.ndarray:
    """Rest, 0 → 10 V, 10 → 0 V, a 3-sample 10 V pulse, rest: shape (n, 1)."""
    return np.r_[np.zeros(300), np.full(n_hold, 10.0), np.zeros(n_hold), np.full(3, 10.0), np.zeros(3000)][:, None]


def test_registered_with_varied_constants():
    assert len(MEMBERS) >= 4
    assert PLANTS["cc-actuator"] is CCActuator
    reference = CC_PARAMETERS
    fields = ("m", "k", "sigma0", "sigma1", "Fc", "Fs", "vs")
    for name in MEMBERS:
        plant = make_plant(name)
        assert isinstance(plant, CCZooActuator) and plant.axes == ("x",)
        assert "LuGre" in PLANTS[name].describe()
        p = CC_ZOO_SETS[name]
        assert 200.0 <= p.resonance_hz <= 2000.0
        assert 20.0 <= 10 * p.static_gain_um_per_v <= 45.0
        assert p.Fs > p.Fc > 0 and p.sigma0 > 0 and p.vs > 0
    for field in fields:  # every constant varies across the zoo and differs from cc-actuator somewhere
        values = {getattr(CC_ZOO_SETS[n], field) for n in MEMBERS}
        assert len(values) >= 3 and values != {getattr(reference, field)}


@pytest.mark.parametrize("name", MEMBERS)
def test_steps_stay_stable_inside_the_sensor_and_converged(name):
    plant = make_plant(name)
    record = plant.run(steps())
    x = record.columns["x.position"]
    assert np.all(np.isfinite(x))
    hold = 300 + 6000
    stroke = 10 * CC_ZOO_SETS[name].static_gain_um_per_v
    assert abs(x[hold - 1] - stroke) < 0.1 * stroke  # settled near T·10/k (friction holds back a little)
    assert x.max() < 60.0 - 0.01  # the 0–60 µm sensor holds the overshoot
    assert abs(x[-1]) < 0.05 * stroke  # back to rest
    # RK4 at 10 substeps: converged against 40 substeps
    fine = make_plant(name, substeps=40).run(steps()).columns["x.position"]
    assert np.max(np.abs(fine - x)) < 1e-3


@pytest.mark.parametrize("name", MEMBERS)
def test_deterministic_stepping_reset_dac_and_nan(name):
    rng = np.random.default_rng(1)
    u = np.clip(5 + 5 * np.sin(np.arange(900) / 40.0), 0, 10)[:, None] + rng.normal(0, 0.5, (900, 1))
    a, b = make_plant(name, seed=7), make_plant(name, seed=7)
    whole = a.run(u)
    parts = [b.run(u[k:k + size]) for k, size in ((0, 1), (1, 5), (6, 300), (306, 594))]
    for column, values in whole.columns.items():
        assert np.array_equal(np.concatenate([r.columns[column] for r in parts]), values)
    assert np.array_equal(whole.columns["x.applied"], quantise_dac(np.clip(u[:, 0], 0, 10)))
    assert whole.saturated["x"] == int(np.count_nonzero((u < 0) | (u > 10)))
    a.reset()
    assert np.array_equal(a.run(u).columns["x.measured"], whole.columns["x.measured"])
    with pytest.raises(ValueError, match=r"x\[2\].*not finite"):
        a.run(np.array([[1.0], [2.0], [np.inf]]))


def test_noise_floor_reads_the_position():
    plant = make_plant("cc-zoo-sticky", seed=3)
    record = plant.run(design("xt_validation", {}, FS).samples[:, None])  # inside the ADC's range throughout
    floor = noise_floor_um(record, "x")
    assert floor == np.max(np.abs(record.columns["x.measured"] - record.columns["x.position"]))
    assert 0.004 < floor < 0.011


def test_rated_stroke_is_reached():
    for name in MEMBERS:
        plant = make_plant(name)
        low, high = plant.output_range
        x = plant.run(np.full((9000, 1), 10.0)).columns["x.position"]
        assert low == 0.0 and 0.8 * x[-1] < high < x[-1]
