"""The plant zoo (piezolab.plants.zoo): every member a well-behaved, deterministic plant."""

from __future__ import annotations

import numpy as np
import pytest

from piezolab.plants import PLANTS, XTStage, ZooPlant, make_plant, noise_floor_um, quantise_dac, zoo_members
from piezolab.plants import _zoo_kernels as Z
from piezolab.plants.zoo import build_member, range_probe, run_noise_free
from piezolab.plants.zoo_generator import ZOO_SPECS, MemberSpec, generate_axis
from piezolab.plants.zoo_linear import Section, discrete_cascade, discrete_dc_gain
from piezolab.signals import design

FS = 30000
MEMBERS = zoo_members()
RATE_INDEPENDENT = [s.name for s in ZOO_SPECS if s.family != "rate-pi"]
# one member per hysteresis family (the rate-independence checks are per family)
FAMILY_MEMBER = {}
for _spec in ZOO_SPECS:
    FAMILY_MEMBER.setdefault(_spec.family, _spec.name)


def spec_of(name: str) -> MemberSpec:
    return next(s for s in ZOO_SPECS if s.name == name)


def wavy(n: int, seed: int) -> np.ndarray:
    """A 0–10 V random-ish two-axis command with reversals and a few out-of-range samples."""
    rng = np.random.default_rng(seed)
    t = np.arange(n) / FS
    u = 5.0 + 4.0 * np.sin(2 * np.pi * 37.0 * t[:, None] + rng.uniform(0, 6, 2)) + rng.normal(0, 0.6, (n, 2))
    return u


# --------------------------------------------------------------------------- catalogue


def test_catalogue_is_registered_and_described():
    assert len(MEMBERS) >= 12
    assert PLANTS["xt-stage"] is XTStage
    for name in MEMBERS:
        plant = make_plant(name, seed=1)
        assert isinstance(plant, ZooPlant) and plant.name == name
        assert plant.axes == ("x", "y")
        assert plant.internal_signals == ("drive", "hysteresis", "creep", "sensor_true")
        line = PLANTS[name].describe()
        assert "driver" in line and "flexure" in line and "noise" in line and "offset" in line
        low, high = plant.sensor_range
        out_low, out_high = plant.output_range
        assert low <= out_low < out_high <= high
        assert 1e-3 <= plant.noise_std_um <= 5e-3


def test_the_base_class_is_not_a_member():
    with pytest.raises(TypeError, match="make_plant"):
        ZooPlant()
    with pytest.raises(ValueError, match="unknown zoo member 'zoo-nope'.*zoo-pi-sym"):
        build_member("zoo-nope")


def test_catalogue_covers_the_issue_classes():
    specs = {s.name: s for s in ZOO_SPECS}
    families = {s.family for s in ZOO_SPECS}
    assert {"pi-sym", "pi-asym", "preisach", "kp", "duhem", "coleman-hodgdon", "bw-asym", "rate-pi"} <= families
    combos = [(s.driver_order, s.delay, s.flexure_hz, s.flexure_zeta) for s in ZOO_SPECS]
    assert len(set(combos)) == len(combos)
    assert {s.driver_order for s in ZOO_SPECS} == {1, 2, 3} and {s.delay for s in ZOO_SPECS} == {0, 1, 2, 3}
    axes = {name: [generate_axis(s, j) for j in range(2)] for name, s in specs.items()}
    lightly = [n for n, a in axes.items() if all(x.flexure.zeta <= 0.05 and x.flexure.freq_hz >= 2000 for x in a)]
    assert lightly
    assert any(all(x.offset_um >= 15 for x in a) for a in axes.values())
    assert any(max(x.creep_tau_s, default=0) >= 0.8 for a in axes.values() for x in a)
    everything = specs["zoo-everything"]
    assert everything.family == "duhem" and everything.creep_tau_s and everything.flexure_zeta <= 0.05
    assert all(x.offset_um >= 10 for x in axes["zoo-everything"])
    for a in axes.values():
        for x in a:
            assert 0.02 <= x.flexure.zeta <= 0.95 and 500 <= x.flexure.freq_hz <= 5000
            assert 15 <= x.stroke_um <= 80 and 0 <= x.offset_um <= 20 and 1e-3 <= x.noise_um <= 5e-3
            assert all(0.01 <= t <= 1.0 for t in x.creep_tau_s)
        assert a[0] != a[1]  # each axis has its own numbers


# stroke (x), flexure frequency (y), offset (x), noise (y), sensor range: the generator's output, pinned
PINNED = {
    "zoo-pi-sym": (32.41871405420622, 2036.4533507221663, 2.0410852738380276, 0.0039633566030656195, (0.0, 40.0)),
    "zoo-pi-asym": (40.48939566282636, 2840.829988950438, 5.506471886753191, 0.0038419841041979876, (-70.0, 120.0)),
    "zoo-preisach": (45.974102397454736, 1649.5139784834716, 3.925626414968577, 0.002403684755768478, (-5.0, 75.0)),
    "zoo-kp": (29.678613031053857, 981.0424773181968, 5.30130036907325, 0.004035808072868727, (-20.0, 60.0)),
    "zoo-duhem": (49.763814931211144, 4340.322697926316, 3.994375513650261, 0.0029815937096230962, (-35.0, 115.0)),
    "zoo-coleman-hodgdon": (15.82871619519828, 768.0958933190627, 1.7668309791560497, 0.0015924384882934467, (-5.0, 45.0)),
    "zoo-bw-asym": (59.546272103288985, 2326.2689482473193, 3.5363158016677176, 0.004015368487170783, (-65.0, 140.0)),
    "zoo-rate": (32.06536360695892, 2879.0455335179095, 1.2136348008599347, 0.004853007762074146, (0.0, 55.0)),
    "zoo-creep": (31.409611531065952, 2337.7566834814706, 3.2908908278111886, 0.003380793110831604, (0.0, 40.0)),
    "zoo-resonant": (28.971406847185676, 4384.291904925991, 5.782716599274787, 0.0011432168705223474, (-35.0, 85.0)),
    "zoo-offset": (36.10848600698388, 653.7960158911393, 16.789851157405238, 0.004216874663133379, (0.0, 75.0)),
    "zoo-driver3": (53.33118189033784, 1205.8086769593888, 5.932182337910497, 0.0046702907748266435, (-20.0, 100.0)),
    "zoo-everything": (39.17472583615618, 2024.3761337247965, 13.289191993195141, 0.00449576173087852, (-50.0, 125.0)),
}


def test_pinned_parameters():
    assert set(PINNED) == set(MEMBERS)
    for name, (stroke, flex_hz, offset, noise, sensor_range) in PINNED.items():
        member = build_member(name)
        x, y = member.axes
        assert x.stroke_um == pytest.approx(stroke, rel=1e-12)
        assert y.flexure.freq_hz == pytest.approx(flex_hz, rel=1e-12)
        assert x.offset_um == pytest.approx(offset, rel=1e-12)
        assert y.noise_um == pytest.approx(noise, rel=1e-12)
        assert member.sensor_range == sensor_range


# --------------------------------------------------------------------------- plant contract


@pytest.mark.parametrize("name", MEMBERS)
def test_deterministic_stepping_and_reset(name):
    u = wavy(1500, seed=len(name))
    a, b, c = make_plant(name, seed=4), make_plant(name, seed=4), make_plant(name, seed=5)
    whole = a.run(u)
    # sample by sample (and in uneven blocks) gives the same record bit for bit
    rows, k = [], 0
    for size in [1, 1, 2, 7, 1, 300, 1, 13, 1000, 174]:
        assert np.array_equal(b.measure(), [whole.columns["x.measured"][k], whole.columns["y.measured"][k]])
        rows.append(b.run(u[k:k + size]))
        k += size
    assert k == len(u)
    for column, values in whole.columns.items():
        assert np.array_equal(np.concatenate([r.columns[column] for r in rows]), values), column
    assert not np.array_equal(c.run(u).columns["x.measured"], whole.columns["x.measured"])
    # reset: back to rest, the same record again
    a.reset()
    fresh = make_plant(name, seed=4)
    assert np.array_equal(a._state, fresh._state)
    again = a.run(u)
    for column, values in whole.columns.items():
        assert np.array_equal(again.columns[column], values), column
    rest = make_plant(name, seed=4).true_state()
    for axis, j in (("x", 0), ("y", 1)):
        assert rest[axis]["position"] == 0.0 and rest[axis]["hysteresis"] == 0.0
        assert rest[axis]["sensor_true"] == a.axis_parameters[axis].offset_um


@pytest.mark.parametrize("name", MEMBERS)
def test_dac_clamp_and_nan_fault(name):
    plant = make_plant(name)
    u = np.array([[-1.0, 11.0], [3.3333, 10.0], [12.0, 0.0], [5.0, -0.2]])
    record = plant.run(u)
    expected = quantise_dac(np.clip(u, 0.0, 10.0))
    assert np.array_equal(record.columns["x.applied"], expected[:, 0])
    assert np.array_equal(record.columns["y.applied"], expected[:, 1])
    assert record.saturated == {"x": 2, "y": 2} and plant.saturation_counts == {"x": 2, "y": 2}
    state = plant._state.copy()
    bad = np.array([[1.0, 1.0], [2.0, np.nan], [3.0, 3.0]])
    with pytest.raises(ValueError, match=r"y\[1\].*nan.*sample 1.*'y'.*nothing applied"):
        plant.run(bad)
    assert np.array_equal(plant._state, state)


@pytest.mark.parametrize("name", MEMBERS)
def test_delay_is_two_samples_plus_the_members(name):
    plant = make_plant(name)
    u = np.zeros((20, 2))
    u[5:, 0] = 2.0
    position = plant.run(u).columns["x.position"]
    first = int(np.flatnonzero(position != 0.0)[0])
    assert first == 5 + 2 + spec_of(name).delay


# --------------------------------------------------------------------------- physics


def _probe_columns(name):
    member = build_member(name)
    probe = range_probe()
    return member, run_noise_free(member.params, np.repeat(probe[:, None], 2, axis=1))


@pytest.mark.parametrize("name", MEMBERS)
def test_stroke_inside_the_sensor_range(name):
    """Triangle 0→10→0 V, long 0↔10 V steps, pulses of 1–6 samples (the validation's are 3), chirps: all inside."""
    member, columns = _probe_columns(name)
    low, high = member.sensor_range
    true = columns["sensor_true"]
    margin = 6 * max(a.noise_um for a in member.axes)
    assert true.min() > low + margin and true.max() < high - margin
    # and the measured records of the paper's validation signal and sweep never touch an ADC end
    for signal in ("xt_validation", "swept_sine"):
        plant = make_plant(name)
        v = design(signal, {}, FS).samples
        record = plant.run(np.column_stack([v, v[::-1]]))
        for axis in plant.axes:
            measured = record.columns[f"{axis}.measured"]
            assert measured.min() > low and measured.max() < high
    # quasi-static major loop on the triangle's rising half: rises, reaches the stroke
    n = int(0.2 * FS)
    for j, axis in enumerate(member.axes):
        rising = columns["position"][: n, j]
        assert np.all(np.diff(rising[200:]) > -0.002 * axis.stroke_um)
        reading = columns["sensor_true"][: n, j]
        assert member.output_range[1] < reading[-1] + 1e-9


def _reversing_path(seed: int) -> np.ndarray:
    """Piecewise-linear 0–10 V input with nested reversals (minor loops)."""
    rng = np.random.default_rng(seed)
    turns = np.r_[0.0, 10.0, 2.0, 8.0, 4.0, 9.5, rng.uniform(0, 10, 12), 0.0]
    return np.concatenate([np.linspace(a, b, 40, endpoint=False) for a, b in zip(turns[:-1], turns[1:])] + [[0.0]])


@pytest.mark.parametrize("name", sorted(set(FAMILY_MEMBER.values()) & set(RATE_INDEPENDENT)))
def test_hysteresis_is_rate_independent(name):
    """The same path sampled twice as densely gives the same h at the common samples."""
    member = build_member(name)
    for j in range(2):
        p = member.params[j]
        v = _reversing_path(j)
        dense = np.empty(2 * len(v) - 1)
        dense[0::2] = v
        dense[1::2] = 0.5 * (v[:-1] + v[1:])
        h, h_dense = Z.hysteresis_path(v, p), Z.hysteresis_path(dense, p)
        assert np.max(np.abs(h - h_dense[0::2])) < 1e-9
        # a path with hysteresis: the loop is open (descending above ascending at 5 V)
        up = Z.hysteresis_path(np.linspace(0, 10, 401), p)
        down = Z.hysteresis_path(np.r_[np.linspace(0, 10, 401), np.linspace(10, 0, 401)[1:]], p)[400:][::-1]
        assert np.max(down - up) > 0.02 * up[-1]


def _loop_width(p, frequency_hz):
    n = int(FS / frequency_hz)
    t = np.arange(3 * n) / FS
    v = 5.0 - 5.0 * np.cos(2 * np.pi * frequency_hz * t)
    h = Z.hysteresis_path(v, p)[2 * n:]
    v = v[2 * n:]
    # descending minus ascending at v ≈ 5 V
    rising, falling = h[: n // 2], h[n // 2:]
    return float(np.interp(5.0, v[n // 2:][::-1], falling[::-1]) - np.interp(5.0, v[: n // 2], rising))


def test_rate_member_loop_widens_with_rate():
    member = build_member("zoo-rate")
    for j in range(2):
        widths = [_loop_width(member.params[j], f) for f in (1.0, 10.0, 100.0)]
        assert widths[0] > 0 and widths[1] > 1.03 * widths[0] and widths[2] > 1.15 * widths[1]
        # and sampling its path twice as densely is *not* the same (the rate enters)
        v = _reversing_path(j)
        dense = np.empty(2 * len(v) - 1)
        dense[0::2], dense[1::2] = v, 0.5 * (v[:-1] + v[1:])
        assert np.max(np.abs(Z.hysteresis_path(v, member.params[j]) - Z.hysteresis_path(dense, member.params[j])[0::2])) > 1e-3


def _step_position(name, seconds):
    member = build_member(name)
    u = np.full((int(seconds * FS), 2), 10.0)
    return member, run_noise_free(member.params, u)["position"]


@pytest.mark.parametrize("name", MEMBERS)
def test_creep_only_where_there_is_creep(name):
    member, y = _step_position(name, 2.0)
    early, late = y[int(0.05 * FS)], y[-1]
    stroke = np.array([a.stroke_um for a in member.axes])
    if spec_of(name).creep_tau_s:
        assert np.all(late - early > 0.005 * stroke)  # slow drift after the step
        assert np.all(np.abs(late - stroke) < 0.05 * stroke)  # (a step is not the quasi-static ramp)
    else:
        assert np.all(np.abs(late - early) < 1e-4 * stroke)


@pytest.mark.parametrize("name", MEMBERS)
def test_resonance_rings_where_lightly_damped(name):
    member, y = _step_position(name, 0.02)
    settled = y[-1]
    peak = y.max(axis=0)
    for j, axis in enumerate(member.axes):
        overshoot = (peak[j] - settled[j]) / settled[j]
        crossings = np.count_nonzero(np.diff(np.sign(y[: int(0.01 * FS), j] - settled[j])) != 0)
        if axis.flexure.zeta <= 0.1:
            assert overshoot > 0.2 and crossings >= 6
        elif axis.flexure.zeta >= 0.6:
            assert overshoot < 0.1


def test_linear_parts_are_exact_zoh():
    ts = 1.0 / FS
    sections = (Section(4000.0), Section(3000.0, 0.7))
    phi, gamma, c = discrete_cascade(sections, ts, dc_gain=0.98)
    assert discrete_dc_gain(phi, gamma, c) == pytest.approx(0.98, rel=1e-12)
    w1, w2 = 2 * np.pi * 4000.0, 2 * np.pi * 3000.0
    poles = np.r_[-w1, w2 * (-0.7 + 1j * np.sqrt(1 - 0.49)), w2 * (-0.7 - 1j * np.sqrt(1 - 0.49))]
    assert np.allclose(np.sort_complex(np.linalg.eigvals(phi)), np.sort_complex(np.exp(poles * ts)), atol=1e-12)


def test_noise_floor_on_a_validation_record():
    v = design("xt_validation", {}, FS).samples
    for name in ("zoo-pi-sym", "zoo-everything"):
        plant = make_plant(name, seed=2)
        record = plant.run(np.column_stack([v, v]))
        for axis in plant.axes:
            sigma = plant.axis_parameters[axis].noise_um
            lsb = (plant.sensor_range[1] - plant.sensor_range[0]) / 65536
            floor = noise_floor_um(record, axis)
            assert 2 * sigma < floor < 5 * sigma + lsb
            assert floor == np.max(np.abs(record.columns[f"{axis}.measured"] - record.columns[f"{axis}.sensor_true"]))
    with pytest.raises(ValueError, match="axis 'z'"):
        noise_floor_um(record, "z")


def test_simulated_stage_driver_runs_a_zoo_member():
    from services.stage.driver import SimulatedStageDriver

    driver = SimulatedStageDriver(plant="zoo-everything", seed=3)
    plant = make_plant("zoo-everything")
    assert driver.info.sensor_range == plant.sensor_range and driver.info.output_range == plant.output_range
    assert "x.sensor_true" in driver.apply(np.full((10, 2), 5.0))


def test_preisach_relays_match_testing_every_relay():
    """The kernel's sorted-threshold update equals the plain rule (on at v ≥ α, off at v ≤ β) relay by relay."""
    member = build_member("zoo-preisach")
    for j, axis in enumerate(member.axes):
        h = axis.hysteresis
        p = member.params[j]
        v = _reversing_path(10 + j)
        state = np.zeros(len(h.first))
        expected = []
        for value in v:
            state = np.where(value >= h.first, 1.0, np.where(value <= h.second, 0.0, state))
            s = h.linear * value + float(np.sum(h.weight * state))
            expected.append(s * (p[Z.P_POLY1] + s * (p[Z.P_POLY2] + s * p[Z.P_POLY3])))
        assert np.max(np.abs(Z.hysteresis_path(v, p) - np.array(expected))) < 1e-9


# --------------------------------------------------------------------------- closed loops


def _executor_run(name, compiled, reference):
    from piezolab.control import PID
    from piezolab.control.tracking import PrePositioner
    from services.stage.driver import SimulatedStageDriver
    from services.stage.executor import Executor

    chunks = []
    executor = Executor(SimulatedStageDriver(name, seed=0), compiled_loops=compiled)
    outcome = executor.run_colocated({"x": PID(kp=0.02, ki=0.003), "y": PID(kp=0.01, ki=0.002)}, reference, reset=True,
                                     preposition=PrePositioner([reference[0, 0] - 2, reference[0, 1] - 2], band_um=0.05,
                                                              max_samples=6000),
                                     on_chunk=lambda columns, start: chunks.append(columns))
    columns = {k: np.concatenate([c[k] for c in chunks]) for k in chunks[0]}
    return executor, outcome, columns


@pytest.mark.parametrize("name", ["zoo-everything", "zoo-preisach"])
def test_a_closed_loop_runs_compiled_and_stepped_alike(name):
    """The executor's compiled co-located loop steps the zoo kernel too, bit for bit the Python loop; PI tracks."""
    from piezolab.control.compiled import plant_kind

    assert plant_kind(make_plant(name)) is not None
    low, high = make_plant(name).output_range
    t = np.arange(6000) / FS
    r = low + (high - low) * (0.5 - 0.3 * np.cos(2 * np.pi * 5 * t))
    reference = np.column_stack([r, r[::-1]])
    (ex_a, out_a, cols_a), (ex_b, out_b, cols_b) = (_executor_run(name, c, reference) for c in (True, False))
    assert out_a == out_b and out_a.preposition_state == "settled"
    assert list(cols_a) == list(cols_b)
    for column in cols_a:
        assert cols_a[column].tobytes() == cols_b[column].tobytes(), column
    assert ex_a.driver.measure().tobytes() == ex_b.driver.measure().tobytes()
    tracked = cols_a["x.measured"][-3000:] - cols_a["x.reference"][-3000:]
    assert np.max(np.abs(tracked)) < 0.1 * (high - low)


def test_the_zoo_shares_no_code_with_the_models():
    """Plants are written from the physics, models from the estimators' side: the zoo imports
    nothing of piezolab outside piezolab.plants (relative imports stay inside it)."""
    import ast
    from pathlib import Path

    import piezolab.plants as plants

    paths = sorted(Path(plants.__file__).parent.glob("*zoo*.py"))
    assert len(paths) == 5
    for path in paths:
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.ImportFrom) and node.level == 0:
                names = [node.module]
            elif isinstance(node, ast.Import):
                names = [alias.name for alias in node.names]
            else:
                continue
            for name in names:
                assert not name.startswith("piezolab") or name.startswith("piezolab.plants"), (path.name, name)
