"""The reference plants pinned to PLANT.md's checks."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from scipy.integrate import solve_ivp

from piezolab.plants import (
    PLANTS,
    CCActuator,
    XTStage,
    adc,
    adc_code,
    dac_code,
    make_plant,
    quantise_dac,
    rate_independent_bouc_wen,
    safe_state_ramp,
)
from piezolab.plants.xt_stage import XT_AXES

FS = 30000
TOP_V = 32767 * 20 / 65536  # 9.999695 V, the DAC's top code


def triangle(cycles: int = 1, n_axes: int = 1) -> np.ndarray:
    """0 → 10 V → 0 V, 1 s each way at 30 kHz, repeated; shape (n, n_axes)."""
    rise = np.linspace(0.0, 10.0, FS + 1)
    cycle = np.concatenate([rise, rise[-2:0:-1]])  # 2·FS samples, starts at 0, peaks at FS
    u = np.concatenate([np.tile(cycle, cycles), [0.0]])
    return np.repeat(u[:, None], n_axes, axis=1)


def loop_width_percent(y: np.ndarray) -> float:
    """Largest vertical gap between the falling and rising branch at equal input, % of peak."""
    rising, falling = y[: FS + 1], y[2 * FS : FS - 1 : -1]
    return 100.0 * np.max(falling - rising) / np.max(y)


@pytest.fixture(scope="module")
def xt_triangle():
    plant = make_plant("xt-stage")
    record = plant.run(triangle(3, 2))
    rest = plant.run(np.zeros((FS // 10, 2)))
    return record, rest


# ---------------------------------------------------------------------- registry & API


def test_registry_and_attributes():
    assert {"xt-stage", "cc-actuator"} <= set(PLANTS)
    xt, cc = make_plant("xt-stage", seed=3), make_plant("cc-actuator")
    assert isinstance(xt, XTStage) and isinstance(cc, CCActuator)
    assert xt.axes == ("x", "y") and cc.axes == ("x",)
    assert xt.internal_signals == ("w1", "w2", "h")
    assert cc.internal_signals == ("velocity_um_s", "bristle_h", "friction_n")
    for plant in (xt, cc):
        assert plant.fs == 30000.0
        assert plant.input_range == (0.0, 10.0)
        assert plant.dac_range == (-10.0, 10.0) and plant.dac_bits == 16
        assert plant.sensor_range == (0.0, 60.0)
        assert plant.output_range == (0.0, 50.0)
    assert xt.seed == 3
    record = xt.run(np.full((5, 2), 1.0))
    assert record.n_samples == 5
    signals = ("command", "applied", "measured", "position", "w1", "w2", "h")
    expected = {f"{a}.{s}" for a in "xy" for s in signals}
    assert set(record.columns) == expected
    assert all(col.shape == (5,) and col.dtype == np.float64 for col in record.columns.values())


def test_unknown_plant_lists_known_names():
    with pytest.raises(ValueError, match="cc-actuator.*xt-stage"):
        make_plant("nope")
    with pytest.raises(TypeError):
        make_plant("xt-stage", coupling_typo=0.1)


def test_run_rejects_wrong_shape():
    with pytest.raises(ValueError, match="shape"):
        make_plant("xt-stage").run(np.zeros(4))
    with pytest.raises(ValueError, match="shape"):
        make_plant("cc-actuator").run(np.zeros((4, 2)))


# ------------------------------------------------------------------------- xt-stage


@pytest.mark.parametrize(
    "axis, peak, width, remanence", [("x", 50.0, 10.6, 2.9), ("y", 48.0, 10.3, 2.8)]
)
def test_xt_triangle_loop(xt_triangle, axis, peak, width, remanence):
    record, rest = xt_triangle
    y = record.columns[f"{axis}.position"]
    first = y[: 2 * FS + 1]
    measured_width = loop_width_percent(first)
    print(f"{axis}: peak {first.max():.4f} µm, loop width {measured_width:.3f} %, "
          f"rest {rest.columns[f'{axis}.position'][-1]:.4f} µm")
    assert abs(first.max() - peak) < 0.1
    assert abs(measured_width - 10.0) < 1.0  # brief: 10 % ± 1
    assert abs(measured_width - width) < 0.2  # PLANT.md: about 10.6 % (Y: 10.3 %)
    peaks = [y[c * 2 * FS : (c + 1) * 2 * FS].max() for c in range(3)]
    assert max(peaks) - min(peaks) < 0.05
    # Each later cycle repeats the second one.
    assert abs(loop_width_percent(y[2 * FS : 4 * FS + 1]) - loop_width_percent(y[4 * FS :])) < 0.01
    # Remanence at 0 V (PLANT.md: about 2.9 µm; Y rests a little lower).
    final = rest.columns[f"{axis}.position"]
    assert abs(final[-1] - remanence) < 0.1
    assert abs(final[-1] - final[-100]) < 1e-9  # settled


def test_xt_sandwich_equations_one_axis():
    """The recorded signals obey L1, H (w2 = d w1 − h) and L2 of PLANT.md sample by sample."""
    rng = np.random.default_rng(5)
    u = rng.uniform(0, 10, (400, 2))
    record = make_plant("xt-stage").run(u)
    for axis, j in (("x", 0), ("y", 1)):
        a = XT_AXES[axis]
        c = {s: record.columns[f"{axis}.{s}"] for s in ("applied", "w1", "w2", "h", "position")}
        w1, w2, y, ua = c["w1"], c["w2"], c["position"], c["applied"]
        np.testing.assert_allclose(w1[2:], 0.6 * w1[1:-1] + 0.084 * w1[:-2] + 0.245 * ua[1:-1], atol=1e-12)
        np.testing.assert_allclose(w2, a.d * w1 - c["h"], atol=1e-12)
        np.testing.assert_allclose(
            y[2:], a.c1 * y[1:-1] + a.c2 * y[:-2] + w2[1:-1] + a.e2 * w2[:-2], atol=1e-12
        )
        assert y[0] == y[1] == 0.0 and y[2] > 0.0  # u(0) → w1(1) → w2(1) → y(2)


def test_xt_delay_and_row_convention():
    """Row k's outputs do not depend on u(k); u(k) first moves w1 at k+1 and y at k+2."""
    u = np.zeros((6, 2))
    base = make_plant("xt-stage").run(u)
    u[2] = 5.0
    moved = make_plant("xt-stage").run(u)
    for axis in "xy":
        w1, y = moved.columns[f"{axis}.w1"], moved.columns[f"{axis}.position"]
        assert np.all(w1[:3] == 0) and w1[3] > 0
        assert np.all(y[:4] == 0) and y[4] > 0
        assert np.array_equal(base.columns[f"{axis}.measured"][:3], moved.columns[f"{axis}.measured"][:3])


# ---------------------------------------------------------------------- Bouc–Wen H


def _bouc_wen_ode(w1, h0, d, alpha, beta, gamma):
    """Reference: integrate dh/dλ = sαd − βh − γs|h| along each increment with solve_ivp."""
    h = [h0]
    for dw in np.diff(w1):
        s = np.sign(dw)
        sol = solve_ivp(lambda lam, x: s * alpha * d - beta * x - gamma * s * np.abs(x),
                        (0.0, abs(dw)), [h[-1]], rtol=1e-12, atol=1e-14, method="DOP853")
        h.append(sol.y[0, -1])
    return np.array(h)


@pytest.mark.parametrize("axis", ["x", "y"])
def test_bouc_wen_closed_form_matches_ode(axis):
    a = XT_AXES[axis]
    rng = np.random.default_rng(11)
    w1 = np.concatenate([[0.0], np.cumsum(rng.uniform(-3, 3, 40))])
    h = rate_independent_bouc_wen(w1, a.d, a.alpha, a.beta, a.gamma)
    reference = _bouc_wen_ode(w1, 0.0, a.d, a.alpha, a.beta, a.gamma)
    np.testing.assert_allclose(h, reference, atol=1e-9)
    assert np.any(h > 0) and np.any(h < 0)  # the path crosses h = 0 both ways


@pytest.mark.parametrize("axis", ["x", "y"])
def test_bouc_wen_is_rate_independent(axis):
    """Sampling the same w1 path twice (and 8 times) as densely gives the same h to 1e−9."""
    a = XT_AXES[axis]
    rng = np.random.default_rng(2)
    # Large steps (pulses) and small ones, reversals everywhere.
    w1 = np.concatenate([[0.0], np.cumsum(rng.choice([-1, 1], 300) * rng.exponential(1.5, 300))])
    h = rate_independent_bouc_wen(w1, a.d, a.alpha, a.beta, a.gamma)
    for factor in (2, 8):
        fine_t = np.arange((len(w1) - 1) * factor + 1) / factor
        fine = np.interp(fine_t, np.arange(len(w1)), w1)
        h_fine = rate_independent_bouc_wen(fine, a.d, a.alpha, a.beta, a.gamma)
        assert np.max(np.abs(h_fine[::factor] - h)) < 1e-9


def test_bouc_wen_special_cases():
    # c = β − γ = 0 on the branch towards 0, and a sample without motion.
    path = [0.0, 2.0, -1.0, -1.0, 3.0]
    h = rate_independent_bouc_wen(path, 4.0, 0.3, 0.2, 0.2)
    dense = rate_independent_bouc_wen(np.interp(np.arange(17) / 4, np.arange(5), path), 4.0, 0.3, 0.2, 0.2)
    np.testing.assert_allclose(dense[::4], h, atol=1e-12)
    assert h[2] == h[3]
    np.testing.assert_allclose(h, _bouc_wen_ode(path, 0.0, 4.0, 0.3, 0.2, 0.2), atol=1e-9)
    # β < γ (c < 0 on the branch towards 0).
    h = rate_independent_bouc_wen(path, 4.0, 0.3, 0.1, 0.3)
    dense = rate_independent_bouc_wen(np.interp(np.arange(17) / 4, np.arange(5), path), 4.0, 0.3, 0.1, 0.3)
    np.testing.assert_allclose(dense[::4], h, atol=1e-12)
    np.testing.assert_allclose(h, _bouc_wen_ode(path, 0.0, 4.0, 0.3, 0.1, 0.3), atol=1e-9)
    # Saturation value on a long monotone path: α d / (β + γ).
    a = XT_AXES["x"]
    assert rate_independent_bouc_wen([0.0, 100.0], a.d, a.alpha, a.beta, a.gamma)[-1] == pytest.approx(
        a.alpha * a.d / (a.beta + a.gamma), rel=1e-12)


# ------------------------------------------------------------------ DAC, ADC, faults


def test_dac_clamp_and_quantisation():
    commands = np.array([-1.0, 0.0, 1e-5, 5.0, 9.9999, 10.0, 10.5, 12.0])
    plant = make_plant("xt-stage")
    record = plant.run(np.stack([commands, commands[::-1]], axis=1))
    applied = record.columns["x.applied"]
    lsb = 20 / 65536
    expected = np.array([0.0, 0.0, 0.0, 5.0, 32767 * lsb, 32767 * lsb, 32767 * lsb, 32767 * lsb])
    assert np.array_equal(applied, expected)
    assert np.array_equal(record.columns["y.applied"], expected[::-1])
    assert applied[-1] == pytest.approx(9.999695, abs=5e-7)
    assert np.array_equal(dac_code(applied), [0, 0, 0, 16384, 32767, 32767, 32767, 32767])
    assert np.array_equal(record.columns["x.command"], commands)
    assert record.saturated == {"x": 3, "y": 3}  # −1, 10.5, 12 V
    plant.run(np.array([[11.0, 5.0]]))
    assert plant.saturation_counts == {"x": 4, "y": 3}
    plant.reset()
    assert plant.saturation_counts == {"x": 0, "y": 0}


def test_converter_helpers():
    assert dac_code(-10.0) == -32768 and dac_code(10.0) == 32767 and dac_code(-20.0) == -32768
    assert quantise_dac(1.0) == pytest.approx(1.0, abs=20 / 65536 / 2)
    assert quantise_dac(10.5) == TOP_V
    assert np.array_equal(adc_code([-1.0, 0.0, 30.0, 60.0, 70.0]), [0, 0, 32768, 65535, 65535])
    assert adc(30.0) == 30.0 and adc(100.0) == 65535 * 60 / 65536


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
@pytest.mark.parametrize("name", ["xt-stage", "cc-actuator"])
def test_non_finite_command_applies_nothing(name, bad):
    plant = make_plant(name)
    n_axes = len(plant.axes)
    plant.run(np.full((100, n_axes), 3.0))
    before, state = plant.measure(), plant._state.copy()
    u = np.full((50, n_axes), 4.0)
    u[17, n_axes - 1] = bad
    axis = plant.axes[n_axes - 1]
    with pytest.raises(ValueError, match=rf"sample 17, axis '{axis}'"):
        plant.run(u)
    assert np.array_equal(plant.measure(), before) and np.array_equal(plant._state, state)
    assert plant.saturation_counts == {a: 0 for a in plant.axes}
    # And the continuation is that of a plant that never saw the bad block.
    twin = make_plant(name)
    twin.run(np.full((100, n_axes), 3.0))
    ok = np.full((20, n_axes), 4.0)
    a, b = plant.run(ok), twin.run(ok)
    assert all(np.array_equal(a.columns[k], b.columns[k]) for k in a.columns)


def test_sensor_noise_floor():
    """Measured − true at a constant position over 5000 samples: ~2.0 nm RMS, ~7.4 nm max."""
    maxima = []
    for seed in range(6):
        plant = make_plant("xt-stage", seed=seed)
        plant.run(np.full((FS, 2), 5.0))  # settle
        record = plant.run(np.full((5000, 2), 5.0))
        for axis in "xy":
            y = record.columns[f"{axis}.position"]
            assert np.ptp(y) < 1e-9 and 20.0 < y[0] < 40.0  # constant, mid-range
            error_nm = 1000.0 * (record.columns[f"{axis}.measured"] - y)
            rms, peak = np.sqrt(np.mean(error_nm**2)), np.max(np.abs(error_nm))
            print(f"seed {seed} {axis}: noise {rms:.3f} nm RMS, {peak:.3f} nm max")
            assert 1.9 < rms < 2.1  # 2 nm Gaussian ⊕ 0.92 nm ADC steps: 2.02 nm expected
            assert 6.0 < peak < 10.0  # the largest of 5000 draws: 3.3σ … 4.8σ
            maxima.append(peak)
            codes = record.columns[f"{axis}.measured"] / (60 / 65536)
            assert np.array_equal(codes, np.round(codes))  # on the ADC grid
    assert abs(np.median(maxima) - 7.4) < 1.0  # PLANT.md: about 7.4 nm at most


def test_measure_is_the_next_rows_value_and_draws_nothing():
    plant = make_plant("xt-stage", seed=4)
    plant.run(np.full((300, 2), 6.0))
    first, second = plant.measure(), plant.measure()
    assert np.array_equal(first, second)
    record = plant.run(np.full((3, 2), 6.0))
    assert np.array_equal([record.columns["x.measured"][0], record.columns["y.measured"][0]], first)


# ---------------------------------------------------------------------- determinism


def _run_all(plant, u):
    record = plant.run(u)
    return {k: v.copy() for k, v in record.columns.items()}


@pytest.mark.parametrize("name", ["xt-stage", "cc-actuator"])
def test_seeded_determinism_and_reset(name):
    rng = np.random.default_rng(9)
    n_axes = len(PLANTS[name].axes)
    u = rng.uniform(-1, 11, (3000, n_axes))
    a = _run_all(make_plant(name, seed=1), u)
    b = _run_all(make_plant(name, seed=1), u)
    c = _run_all(make_plant(name, seed=2), u)
    assert all(np.array_equal(a[k], b[k]) for k in a)
    assert not np.array_equal(a["x.measured"], c["x.measured"])
    assert np.array_equal(a["x.position"], c["x.position"])  # noise never feeds back
    plant = make_plant(name, seed=1)
    plant.run(rng.uniform(0, 10, (1234, n_axes)))
    plant.reset()
    again = _run_all(plant, u)
    assert all(np.array_equal(a[k], again[k]) for k in a)


def test_axes_have_independent_noise():
    record = make_plant("xt-stage").run(np.zeros((2000, 2)) + 5.0)
    assert not np.array_equal(record.columns["x.measured"][500:] - record.columns["x.position"][500:],
                              record.columns["y.measured"][500:] - record.columns["y.position"][500:])


def test_numpy_block_draws_equal_single_draws():
    """The property the noise buffer relies on (it also always draws the same block size)."""
    block = np.random.Generator(np.random.PCG64(7)).standard_normal(1000)
    generator = np.random.Generator(np.random.PCG64(7))
    single = np.array([generator.standard_normal() for _ in range(1000)])
    assert np.array_equal(block, single)


def _stepped(plant, u, cuts):
    """Run u in chunks cut at ``cuts``; single-sample chunks as a closed loop would."""
    pieces = []
    edges = [0, *sorted(set(cuts)), len(u)]
    for lo, hi in zip(edges[:-1], edges[1:]):
        if hi - lo == 1:
            y = plant.measure()
            record = plant.run(u[lo][None, :])
            assert np.array_equal(y, [record.columns[f"{a}.measured"][0] for a in plant.axes])
        else:
            record = plant.run(u[lo:hi])
        pieces.append(record)
    return {k: np.concatenate([p.columns[k] for p in pieces]) for k in pieces[0].columns}, pieces


@settings(max_examples=20, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    name=st.sampled_from(["xt-stage", "cc-actuator"]),
    seed=st.integers(0, 2**31),
    n=st.integers(1, 12000),
    data=st.data(),
)
def test_stepping_equals_whole_run(name, seed, n, data):
    """Sample by sample (measure/run(u[None])) and in chunks = one whole run, bit for bit."""
    rng = np.random.default_rng(seed)
    n_axes = len(PLANTS[name].axes)
    u = rng.uniform(-2.0, 12.0, (n, n_axes))  # saturating on both sides
    held = np.repeat(rng.uniform(0.0, 10.0, (n // 50 + 1, n_axes)), 50, axis=0)[:n]
    mask = rng.random(n) < 0.5  # half the samples piecewise constant, half jumping
    u[mask] = held[mask]
    cuts = data.draw(st.lists(st.integers(1, max(1, n - 1)), max_size=8))
    singles = data.draw(st.lists(st.integers(0, n - 1), max_size=30))
    for i in singles:  # make some single-sample chunks
        cuts += [i, i + 1]
    cuts = [c for c in cuts if 0 < c < n]
    whole_plant, stepped_plant = make_plant(name, seed=seed), make_plant(name, seed=seed)
    whole = whole_plant.run(u)
    stepped, pieces = _stepped(stepped_plant, u, cuts)
    assert all(np.array_equal(whole.columns[k], stepped[k]) for k in whole.columns)
    assert np.array_equal(whole_plant.measure(), stepped_plant.measure())
    assert whole_plant.saturation_counts == stepped_plant.saturation_counts
    assert sum(p.saturated["x"] for p in pieces) == whole.saturated["x"]


def test_closed_loop_per_sample_equals_whole_waveform():
    """A controller loop sample by sample, then its command sequence replayed at once."""
    for name in ("xt-stage", "cc-actuator"):
        loop = make_plant(name, seed=5)
        n_axes = len(loop.axes)
        commands = []
        integral = np.zeros(n_axes)
        for k in range(20000):  # 2/3 s of integral control to 20 µm
            y = loop.measure()
            integral += 0.002 * (20.0 - y)
            u = integral.copy()
            if k == 5000:
                u[:] = 15.0  # one saturating kick
            loop.run(u[None, :])
            commands.append(u)
        replay = make_plant(name, seed=5)
        replay.run(np.array(commands))
        assert np.array_equal(loop.measure(), replay.measure())
        assert np.array_equal(loop._state, replay._state)
        assert abs(loop.true_state()["x"]["position"] - 20.0) < 0.05


# -------------------------------------------------------------------------- coupling


def test_coupling_adds_other_axis_to_sensor():
    rng = np.random.default_rng(3)
    u = np.stack([np.full(4000, 8.0), rng.uniform(0, 3, 4000)], axis=1)
    plain = make_plant("xt-stage", seed=1).run(u)
    coupled = make_plant("xt-stage", seed=1, coupling=0.05).run(u)
    for axis, other in (("x", "y"), ("y", "x")):
        assert np.array_equal(plain.columns[f"{axis}.position"], coupled.columns[f"{axis}.position"])
        shift = coupled.columns[f"{axis}.measured"] - plain.columns[f"{axis}.measured"]
        np.testing.assert_allclose(shift, 0.05 * coupled.columns[f"{other}.position"], atol=60 / 65536 * 1.01)
    assert make_plant("xt-stage").coupling == 0.0


# ---------------------------------------------------------------------- cc-actuator


def test_cc_triangle_peak_and_rest():
    plant = make_plant("cc-actuator")
    record = plant.run(triangle(1, 1))
    rest = plant.run(np.zeros((FS // 10, 1)))
    y = record.columns["x.position"]
    print(f"cc: peak {y.max():.4f} µm, rest {rest.columns['x.position'][-1]:.4f} µm")
    assert abs(y.max() - 47.0) < 0.3  # (T·10 V − Fs)/k
    assert abs(rest.columns["x.position"][-1] - 3.0) < 0.3  # Fs/k
    friction = record.columns["x.friction_n"]
    assert np.max(np.abs(friction)) < 3.0 + 0.1  # never beyond the static friction (+ viscous)


def test_cc_substeps_converged():
    rng = np.random.default_rng(0)
    step = np.r_[np.zeros(100), np.full(3000, 5.0), np.zeros(3000), np.full(3000, 10.0)]
    pulses = np.repeat(rng.uniform(-2, 12, 600), 10)
    for u in (triangle(1, 1)[::10], step[:, None], pulses[:, None]):
        coarse = make_plant("cc-actuator", substeps=10).run(u).columns["x.position"]
        fine = make_plant("cc-actuator", substeps=40).run(u).columns["x.position"]
        assert np.max(np.abs(coarse - fine)) < 1e-4


def test_cc_friction_free_static_gain():
    plant = make_plant("cc-actuator", friction_free=True)
    record = plant.run(np.full((FS // 5, 1), 5.0))
    assert record.columns["x.position"][-1] / record.columns["x.applied"][-1] == pytest.approx(5.0, abs=1e-9)
    assert np.all(record.columns["x.friction_n"] == 0.0) and np.all(record.columns["x.bristle_h"] == 0.0)
    assert plant.parameters["sigma0"] == 0.0
    with pytest.raises(ValueError):
        make_plant("cc-actuator", substeps=0)


# --------------------------------------------------------------------- safe state


def test_safe_state_ramp():
    ramp = safe_state_ramp(5.0, 30000.0)
    assert ramp.shape == (150,) and ramp[-1] == 0.0
    np.testing.assert_allclose(np.diff(np.r_[5.0, ramp]), -1.0 / 30.0)
    odd = safe_state_ramp(1.01, 30000.0)
    assert odd[-1] == 0.0 and np.all(np.diff(np.r_[1.01, odd]) >= -1 / 30 - 1e-12) and len(odd) == 31
    both = safe_state_ramp(np.array([5.0, 2.0]), 30000.0)
    assert both.shape == (150, 2) and np.all(both[-1] == 0.0) and np.all(both[60:, 1] == 0.0)
    assert np.array_equal(safe_state_ramp(0.0, 30000.0), [0.0])
    up = safe_state_ramp(0.0, 30000.0, target=1.0)
    assert up[-1] == 1.0 and np.all(np.diff(up) > 0)


@pytest.mark.parametrize("name", ["xt-stage", "cc-actuator"])
def test_a_kernel_stepped_in_place_gives_run_s_record(name):
    # What a compiled loop does with kernel_arrays / noise_ahead / noise_position, here from
    # Python: the same samples as plant.run, across a noise refill (8192-draw blocks).
    from piezolab.plants.base import NOISE_BLOCK

    rng = np.random.default_rng(3)
    u = rng.uniform(0.0, 60.0, size=(NOISE_BLOCK + 500, len(make_plant(name).axes)))
    reference = make_plant(name).run(u)
    plant = make_plant(name)
    arrays = plant.kernel_arrays()
    out = np.empty((len(plant.columns), 1))
    rows = []
    for k in range(len(u)):
        noise, position = plant.noise_ahead(1)
        assert arrays.kernel(u[k : k + 1], arrays.params, arrays.state, noise, position, out, arrays.sat_call,
                             arrays.sat_total) == -1
        plant.noise_position = position + 1
        rows.append(out[:, 0].copy())
    stepped = np.array(rows).T
    for i, column in enumerate(plant.columns):
        assert stepped[i].tobytes() == reference.columns[column].tobytes(), column
    assert plant.measure().tolist() == [float(arrays.state[j, arrays.meas_index]) for j in range(len(plant.axes))]
    with pytest.raises(ValueError, match="noise_position"):
        plant.noise_position = -1
