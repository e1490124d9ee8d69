"""CC's compound controller, its errata (PAPER-NOTES 1–4), Theorem 1 and the linear-part fit."""

from __future__ import annotations

import json

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from piezolab.control.base import controller_from_json
from benchmarks.compound import closed_loop, identify_actuator, run_compound_experiment, score_pass
from piezolab.control.certificate import (
    approximation_error,
    certificate_for,
    change_units,
    inside_bound,
    lyapunov,
    minimum_radius,
    theorem1,
)
from piezolab.control.compound import CompoundController, DahlOperator, ElementaryOperator, lqr_matrices
from piezolab.hysteresis import elementary_hysteresis
from piezolab.identify.continuous import SecondOrderActuator, identification_excitation
from piezolab.plants import make_plant
from piezolab.signals import design

REF = design("xt_reference", {}, 30000.0).samples
N = len(REF)
TRUTH = {"k_over_T": 2.0e5, "c_over_T": 12.6, "m_over_T": 0.02}


@pytest.fixture(scope="module")
def experiment():
    return run_compound_experiment(seed=0, passes=3, inputs="dahl")


@pytest.fixture(scope="module")
def adaptive_runs():
    """The same closed loop with the implemented and the printed adaptation sign, and w*."""
    runs = {}
    length = identify_actuator("cc-actuator").friction_length_um_  # the Dahl length the records show
    for sign in (1, -1):
        ctrl = CompoundController(**TRUTH, reference=REF, adapt_sign=sign, inputs="dahl", dahl_length_um=length)
        runs[sign] = (ctrl, closed_loop(ctrl, REF, passes=3, record_features=sign == 1, weight_stride=50))
    good = runs[1][1]
    last = slice(2 * N, 3 * N)
    w_star, epsilon = approximation_error(good["features"][last], -good["friction"][last] / 5.0)
    return runs, w_star, epsilon


# ---------------------------------------------------------------------- linear part (continuous.py)


def identify(friction_free: bool) -> SecondOrderActuator:
    plant = make_plant("cc-actuator", seed=0, friction_free=friction_free)
    record = plant.run(identification_excitation(30000)[:, None])
    assert 0.0 < record.columns["x.position"][1:].min() and record.columns["x.position"].max() < 60.0  # no ADC clip
    return SecondOrderActuator().fit(record.columns["x.applied"], record.columns["x.measured"])


def test_identification_of_the_linear_part():
    clean = identify(friction_free=True)
    for name, value in clean.relative_errors(TRUTH).items():
        assert abs(value) < 1e-3, name  # friction-free: within 0.1 % (measured ≤ 1e-5)
    assert clean.natural_frequency_hz_ == pytest.approx(503.3, abs=0.5)
    assert clean.damping_ratio_ == pytest.approx(0.0996, abs=1e-3)
    assert clean.physical(5.0) == pytest.approx({"m": 0.1, "c": 63.0, "k": 1e6, "T": 5.0}, rel=1e-3)
    rough = identify(friction_free=False)
    errors = rough.relative_errors(TRUTH)
    # LuGre friction: k/T stays within 0.1 %, but the bristles' pre-sliding damping σ1 and
    # stiffness σ0 show up as ~3.5x the damping and a ~22 % lighter mass in a linear fit.
    assert abs(errors["k_over_T"]) < 2e-3
    assert 1.5 < errors["c_over_T"] < 3.5
    assert -0.35 < errors["m_over_T"] < -0.1
    arx = SecondOrderActuator(method="arx").fit(*_clean_record())
    assert abs(arx.relative_errors(TRUTH)["k_over_T"]) < 1e-3 and abs(arx.relative_errors(TRUTH)["c_over_T"]) < 0.02


def _clean_record():
    plant = make_plant("cc-actuator", seed=0, friction_free=True)
    record = plant.run(identification_excitation(30000)[:, None])
    return record.columns["x.applied"], record.columns["x.measured"]


def test_identification_rejects_bad_input():
    with pytest.raises(ValueError, match="method"):
        SecondOrderActuator(method="magic").fit(np.zeros(100), np.zeros(100))
    with pytest.raises(ValueError, match="not fitted"):
        SecondOrderActuator().simulate(np.zeros(10))
    with pytest.raises(ValueError, match="same length"):
        SecondOrderActuator().fit(np.zeros(100), np.zeros(99))


# ---------------------------------------------------------------------- erratum 1: Riccati


def test_riccati_is_the_algebraic_riccati_equation_not_eq16():
    ctrl = CompoundController(**TRUTH)
    A, B, Q, R, P = ctrl.A, ctrl.B, ctrl.Q, ctrl.R, ctrl.P
    scale = np.abs(A.T @ P).max() + np.abs(Q).max()
    care = A.T @ P + P @ A - P @ B @ np.linalg.solve(R, B.T) @ P + Q
    printed = A.T @ P + P @ A + P @ B @ B.T @ P + Q  # CC eq. 16 as printed
    assert np.abs(care).max() < 1e-9 * scale
    assert np.abs(printed).max() > 1e-2 * scale
    assert np.allclose(P, P.T) and np.all(np.linalg.eigvalsh(P) > 0)
    assert np.all(np.linalg.eigvals(A - B @ ctrl.K[None, :]).real < 0)
    np.testing.assert_allclose(ctrl.K, (np.linalg.solve(R, B.T) @ P).ravel())
    assert np.all(ctrl.K < 0)  # B = [0, 0, −T/m]: u2 = −K X pushes with the error


# ---------------------------------------------------------------------- erratum 2: feedforward sign


def test_feedforward_alone_tracks_on_the_friction_free_actuator():
    ctrl = CompoundController(**TRUTH, reference=REF, rbf=False, feedback=False)
    run = closed_loop(ctrl, REF, passes=1, friction_free=True)
    settled = slice(1500, N)  # the start from rest rings out with ζ = 0.1 (τ = 3.2 ms): skip 50 ms
    true_err = np.abs(run["r"] - run["position"])[settled]
    measured_err = np.abs(run["r"] - run["y"])[settled]
    assert true_err.max() < 0.002  # µm (measured 0.0009)
    assert measured_err.max() < 0.012  # the sensor's own noise and LSB (measured 0.0073)
    # eq. 12 as printed, u1 = −(m ẍ_d + c ẋ_d + k x_d)/T, asks for negative voltages throughout
    assert np.all(-ctrl._u1_table < 0.0)
    # without the half-sample ZOH shift the same feedforward lags
    late = closed_loop(CompoundController(**TRUTH, reference=REF, rbf=False, feedback=False, ff_shift=0.0), REF,
                       passes=1, friction_free=True)
    assert np.abs(late["r"] - late["position"])[settled].max() > 20 * true_err.max()


# ---------------------------------------------------------------------- erratum 3: adaptation sign


def test_lyapunov_function_decreases_only_with_the_implemented_sign(adaptive_runs):
    runs, w_star, _ = adaptive_runs
    values = {}
    for sign, (ctrl, run) in runs.items():
        idx = run["weight_index"]
        V = lyapunov(run["X"][idx], w_star - run["weights"], ctrl.P, ctrl.adapt_gain)
        after = idx >= 300  # after the first 10 ms (the start from rest)
        ends = [V[idx < (p + 1) * N][-1] for p in range(3)]
        values[sign] = (V[after][0], ends)
    start, ends = values[1]
    assert ends[0] < start and ends[1] < ends[0] and ends[2] < ends[1]  # measured 1.36 → 1.03, 1.00, 0.97
    assert ends[2] < 0.8 * start
    start, ends = values[-1]
    assert ends[2] > 1e3 * start  # eq. 23's sign: the weights run away and the loop diverges
    bad = runs[-1][1]
    assert np.abs(bad["r"] - bad["y"])[2 * N + 300:].max() > 1.0  # µm


# ---------------------------------------------------------------------- Theorem 1


def test_certificate_numbers():
    ctrl = CompoundController(**TRUTH)
    cert = certificate_for(ctrl, 0.2)
    assert cert.gamma > 0 and cert.eta == pytest.approx(cert.lambda_min_M / (2 * cert.lambda_max_N))
    assert cert.bound == pytest.approx(np.sqrt(cert.alpha / cert.gamma), rel=1e-12)
    assert cert.bound == pytest.approx(2 * 0.2 * np.sqrt(cert.lambda_max_N) / cert.lambda_min_M, rel=1e-12)
    assert cert.alpha == pytest.approx(0.2 ** 2 / cert.eta)
    assert cert.below_stroke and "below the stroke" in cert.explanation
    # any other admissible η gives a larger radius; η ≥ λmin(M)/λmax(N) gives γ ≤ 0
    for factor in (0.3, 1.7):
        other = theorem1(ctrl.A, ctrl.B, ctrl.Q, ctrl.R, 0.2, eta=factor * cert.eta)
        assert other.gamma > 0 and other.bound > cert.bound
    with pytest.raises(ValueError, match="γ"):
        theorem1(ctrl.A, ctrl.B, ctrl.Q, ctrl.R, 0.2, eta=cert.lambda_min_M / cert.lambda_max_N)
    # the same controller in SI: identical gains, vacuous radius
    A, B, Q, R, D = change_units(ctrl.A, ctrl.B, ctrl.Q, ctrl.R, 1e-6, 1e-3)
    from scipy.linalg import solve_continuous_are

    P = solve_continuous_are(A, B, Q, R)
    np.testing.assert_allclose((np.linalg.solve(R, B.T) @ P).ravel(), ctrl.K @ np.linalg.inv(D), rtol=1e-6)
    si = certificate_for(ctrl, 0.2, si=True)
    assert not si.below_stroke and si.bound > 1e3 and "vacuous" in si.explanation
    # The radius minimised over the norm's time unit is no larger than at any unit tried.
    radius = minimum_radius(ctrl, 0.2)
    assert radius["radius_min"] <= radius["radius_at_controller_unit"] == pytest.approx(cert.bound)
    for factor in (1e-2, 0.3, 3.0, 30.0):
        scaled = change_units(ctrl.A, ctrl.B, ctrl.Q, ctrl.R, 1.0, factor)[:4]
        assert radius["radius_min"] <= theorem1(*scaled, 0.2).bound * (1 + 1e-9)


def test_inside_bound():
    X = np.array([[10.0, 0.0, 0.0], [0.0, 3.0, 4.0], [0.1, 0.1, 0.1]])
    assert not inside_bound(X, 5.0) and inside_bound(X, 5.0, after_samples=1)
    assert not inside_bound(X, 4.9, after_samples=1)
    with pytest.raises(ValueError):
        inside_bound(np.zeros((3, 2)), 1.0)


def test_epsilon_is_the_residual_of_the_fitted_network(adaptive_runs):
    runs, w_star, epsilon = adaptive_runs
    run = runs[1][1]
    last = slice(2 * N, 3 * N)
    H = -run["friction"][last] / 5.0
    assert epsilon == pytest.approx(np.max(np.abs(H - run["features"][last] @ w_star)))
    assert 0.05 < epsilon < 0.4  # V; |H| reaches 0.6 V
    assert np.sqrt(np.mean((H - run["features"][last] @ w_star) ** 2)) < 0.1 * np.abs(H).max()


# ---------------------------------------------------------------------- the target


def test_performance_target(experiment):
    out = experiment
    # Identified on the actuator with its friction, ℓ from the records (measured 0.018 vs 0.060).
    assert out["max_err_um"] <= 0.5 * out["max_err_without_rbf_um"]
    assert out["dahl_length_um"] == out["friction_fit"]["length_um"] and out["friction_fit"]["explained"] > 0.5
    assert out["inside_bound"]
    assert out["gamma"] > 0 and out["bound"] == pytest.approx(np.sqrt(out["alpha"] / out["gamma"]))
    assert out["radius_min"] <= out["bound"]
    assert out["radius_over_error"] == pytest.approx(out["radius_min"] / out["max_err_um"])
    assert out["informative"] is (out["radius_over_error"] <= 10.0)
    assert out["settle_ms"] is not None and out["settle_ms"] < 10.0
    assert not out["below_stroke_si"]
    for key in ("max_err_um", "rms_err_um", "settle_ms", "max_err_without_rbf_um", "gamma", "eta", "bound",
                "informative", "inside_bound"):
        assert key in out
    json.dumps(out)


def test_score_pass_settle():
    run = {"r": np.zeros(10), "y": np.array([1.0, 0.5, 0.05, 0.2, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0])}
    score = score_pass(run, 0, 10, skip=2, fs=1000.0)
    assert score["max_err_um"] == 0.2 and score["settle_ms"] == 4.0
    run["y"][-1] = 0.3
    assert score_pass(run, 0, 10, skip=2, fs=1000.0)["settle_ms"] is None


# ---------------------------------------------------------------------- JSON, determinism, anti-windup


def commands(ctrl, n=3000, seed=0):
    plant = make_plant("cc-actuator", seed=seed)
    r = np.tile(REF, 2)
    out = np.empty(n)
    for k in range(n):
        out[k] = ctrl.step(float(plant.measure()[0]), r[k])
        plant.run(np.array([[out[k]]]))
    return out


@pytest.mark.parametrize("options", [{"reference": REF}, {"reference": REF, "inputs": "paper", "centers": (5, 5)},
                                     {"reference": None}])
def test_json_round_trip_is_bit_exact(options):
    ctrl = CompoundController(**TRUTH, **options)
    first = commands(ctrl)
    text = json.dumps(ctrl.to_json())
    again = controller_from_json(json.loads(text))
    assert isinstance(again, CompoundController) and again.to_json() == ctrl.to_json()
    np.testing.assert_array_equal(commands(again), first)
    ctrl.reset()
    np.testing.assert_array_equal(commands(ctrl), first)  # determinism: reset, same commands
    warm = ctrl.with_learned_weights()
    np.testing.assert_array_equal(warm.initial_weights, ctrl.weights)
    np.testing.assert_array_equal(commands(controller_from_json(json.loads(json.dumps(warm.to_json())))),
                                  commands(warm))


def test_anti_windup_and_clamp():
    ctrl = CompoundController(**TRUTH, reference=None)  # a 30 µm step from rest: the command clamps
    plant = make_plant("cc-actuator", seed=0)
    ys, us, integrals = [], [], []
    for _ in range(600):
        y = float(plant.measure()[0])
        u = ctrl.step(y, 30.0)
        plant.run(np.array([[u]]))
        ys.append(y), us.append(u), integrals.append(ctrl._integral)
    ys, us, integrals = np.array(ys), np.array(us), np.array(integrals)
    assert us.min() >= 0.0 and us.max() <= 10.0 and np.sum((us == 0.0) | (us == 10.0)) >= 5
    pushing = ((us == 10.0) & (30.0 - ys > 0)) | ((us == 0.0) & (30.0 - ys < 0))
    held = np.flatnonzero(pushing[1:] & pushing[:-1]) + 1
    assert len(held) > 0 and np.all(integrals[held] == integrals[held - 1])  # frozen while clamped
    assert np.flatnonzero(np.abs(ys - 30.0) > 0.1)[-1] < 100  # settled within 3.3 ms


def test_settings_are_validated():
    with pytest.raises(ValueError, match="adapt_sign"):
        CompoundController(**TRUTH, adapt_sign=0)
    with pytest.raises(ValueError, match="centers"):
        CompoundController(**TRUTH, inputs="paper", centers=(3, 7, 7))
    with pytest.raises(ValueError, match="r_weight"):
        CompoundController(**TRUTH, r_weight=0.0)
    with pytest.raises(ValueError, match="unknown fields"):
        CompoundController.from_json({"type": "compound", "gain": 1.0})


# ---------------------------------------------------------------------- operators and model matrices


@settings(max_examples=50, deadline=None)
@given(st.lists(st.floats(-20.0, 20.0, allow_nan=False), min_size=1, max_size=40))
def test_scalar_elementary_operator_matches_the_array_form(path):
    op = ElementaryOperator()
    np.testing.assert_array_equal([op(x) for x in path], elementary_hysteresis(np.array(path)))


@settings(max_examples=50, deadline=None)
@given(st.lists(st.floats(-20.0, 20.0, allow_nan=False), min_size=2, max_size=30))
def test_dahl_operator_is_rate_independent_and_bounded(path):
    coarse, fine = DahlOperator(2.5), DahlOperator(2.5)
    out_coarse, out_fine = [], []
    previous = 0.0
    for x in path:
        out_coarse.append(coarse(x))
        for t in np.linspace(0.0, 1.0, 5)[1:]:  # the same monotone piece in 4 steps
            value = fine(previous + t * (x - previous))
        out_fine.append(value)
        previous = x
    np.testing.assert_allclose(out_fine, out_coarse, atol=1e-12)
    assert np.all(np.abs(out_coarse) <= 1.0)


def test_model_matrices_are_cc_eq10():
    A, B = lqr_matrices(2e5, 12.6, 0.02, 1.0)
    np.testing.assert_allclose(A, [[0, 1, 0], [0, 0, 1], [0, -1e7, -630.0]])
    np.testing.assert_allclose(B.ravel(), [0, 0, -5e7])  # µm/s² per V: −T/m


# ---------------------------------------------------------------------- no plant constants


def test_the_model_has_no_default_and_the_dahl_input_no_default_length():
    with pytest.raises(TypeError, match="k_over_T"):
        CompoundController(reference=REF)
    assert CompoundController(**TRUTH).inputs == "paper"
    with pytest.raises(ValueError, match="compound.dahl_length_um"):
        CompoundController(**TRUTH, inputs="dahl")
    assert CompoundController(**TRUTH, inputs="dahl", dahl_length_um=1.7).dahl_length_um == 1.7


@pytest.mark.parametrize("length_um", [0.4, 2.0, 9.0])
def test_the_friction_length_is_recovered_from_a_record_that_shows_it(length_um):
    """A record whose unexplained part is a·f_D(x; ℓ) (+ sensor noise): the fit finds ℓ."""
    from piezolab.hysteresis import dahl_operator
    from piezolab.identify.friction import fit_friction_length

    fs, rng = 30000.0, np.random.default_rng(1)
    t = np.arange(18000) / fs
    x_um = 20.0 + 15.0 * np.sin(2 * np.pi * 5.0 * t - np.pi / 2)
    model = {"k_over_T": 2.0e5, "c_over_T": 1e-9, "m_over_T": 1e-12}  # H = (k/T)·x − u
    applied = model["k_over_T"] * x_um * 1e-6 - 0.4 * dahl_operator(x_um, length_um, x0=x_um[0])
    measured = x_um + rng.normal(0.0, 0.002, len(x_um))
    fit = fit_friction_length(model, [(applied, measured)], fs)
    assert fit.length_um == pytest.approx(length_um, rel=0.05)
    assert fit.explained > 0.95 and fit.coefficients[0] == pytest.approx(0.4, rel=0.05)
    # A record without the operator's signature shows no length.
    plain = fit_friction_length(model, [(model["k_over_T"] * x_um * 1e-6 + rng.normal(0, 0.01, len(x_um)), measured)], fs)
    assert plain.length_um is None and plain.explained < 0.5


def test_a_model_with_a_friction_length_gives_the_dahl_input_its_length():
    from piezolab.models.second_order import SecondOrderModel
    from services.control.runner import compound_linear_part

    with_length = SecondOrderModel(**TRUTH, friction_length_um=2.2).to_json()
    spec = compound_linear_part({"type": "compound", "model": with_length, "inputs": "dahl"})
    assert spec["dahl_length_um"] == 2.2 and spec["k_over_T"] == TRUTH["k_over_T"]
    without = SecondOrderModel(**TRUTH).to_json()
    with pytest.raises(ValueError, match="compound.dahl_length_um"):
        compound_linear_part({"type": "compound", "model": without, "inputs": "dahl"})
    assert "dahl_length_um" not in compound_linear_part({"type": "compound", "model": without})


def test_the_default_scales_are_ccs_design_on_ccs_actuator_and_follow_the_models_time_scale():
    """CC's 1 ms and 3 kHz on its own actuator; on a stage s× faster (same ζ and static gain)
    the continuous closed loop A − BK (in 1/s) is s× faster, the observer too (below its cap)."""
    nominal = CompoundController(**TRUTH)
    assert nominal.time_unit_s == pytest.approx(1e-3, rel=1e-12)
    assert nominal.observer_hz == pytest.approx(3000.0, rel=1e-12)
    s = 2.5
    faster = CompoundController(k_over_T=TRUTH["k_over_T"], c_over_T=TRUTH["c_over_T"] / s,
                                m_over_T=TRUTH["m_over_T"] / s ** 2)
    poles = lambda c: np.sort_complex(np.linalg.eigvals(c.A - np.outer(c.B, c.K)) / c.time_unit_s)  # noqa: E731
    assert np.allclose(poles(faster), s * poles(nominal), rtol=1e-9)
    assert faster.observer_hz == pytest.approx(s * 3000.0, rel=1e-12)
    # in each model's own units the gains are the same numbers (in SI: K_p the same, K_d / s, K_i · s)
    assert np.allclose(faster.K, nominal.K, rtol=1e-9)
    capped = CompoundController(k_over_T=TRUTH["k_over_T"], c_over_T=TRUTH["c_over_T"] / 10,
                                m_over_T=TRUTH["m_over_T"] / 100)
    assert capped.observer_hz == pytest.approx(0.3 * 30000.0)
    # explicit values win
    assert CompoundController(**TRUTH, time_unit_s=2e-3, observer_hz=1000.0).time_unit_s == 2e-3
