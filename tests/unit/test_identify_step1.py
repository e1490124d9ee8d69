"""Identification step 1 (XT eq. 5–20) on ``xt-stage`` X driven by the default degenerated signal.

Figures measured on this record (seed 0, 700 samples) are quoted in the docstrings; the
assertions hold them with a margin. The short story: both estimators run, the
normalised first Markov parameter b11 is found, but the split of the dynamics between
L1 and L2 is not — the record fits to its floor with wrong L1/L2 coefficients.
"""

from __future__ import annotations

import warnings

import numpy as np
import pytest

from piezolab.identify import (
    ConvergenceWarning,
    DegenerateSandwichNLS,
    DegenerateSandwichRGIA,
    RGIAState,
    SandwichOrders,
    SettingsError,
    convergence_factor,
    forgetting_factor,
    normalise_truth,
    rgia_step,
    simulate_sandwich,
    step1_report,
)
from piezolab.identify.degenerate import OnlineRegressor, increments, polynomial
from piezolab.identify.nls import simulation_and_jacobian
from piezolab.models.lti import LTIModel
from piezolab.plants import make_plant
from piezolab.signals import design
from plant_truth import xt_stage_truth

TRUTH = xt_stage_truth("x")


def rms(x) -> float:
    return float(np.sqrt(np.mean(np.square(x))))


@pytest.fixture(scope="module")
def record():
    u = design("degenerated", {}, 30000.0).samples
    columns = make_plant("xt-stage", seed=0).run(np.column_stack([u, u])).columns
    return {name: columns[f"x.{name}"] for name in ("applied", "measured", "position", "w1", "w2")}


def _fit(cls, record, output, **settings):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ConvergenceWarning)
        return cls(**settings).fit(record["applied"], record[output])


@pytest.fixture(scope="module")
def fits(record):
    return {(name, output): _fit(cls, record, output)
            for name, cls in (("rgia", DegenerateSandwichRGIA), ("nls", DegenerateSandwichNLS))
            for output in ("position", "measured")}


def _lag(x, d):
    return np.concatenate((np.zeros(d), x[: len(x) - d]))


def oracle_equation(record, output):
    """Eq. 10's regressor built from the *true* ŵ1 = gain·w1 and w2; θ with the best
    order-5 branch polynomial. Returns (H, Δy, θ_true)."""
    w1, w2 = TRUTH.gain * record["w1"], record["w2"]
    du, dw1, dw2, dy = (increments(x) for x in (record["applied"], w1, w2, record[output]))
    H = np.column_stack([_lag(du, 2), -_lag(dw1, 2), -_lag(dw1, 3), _lag(dw2, 2), -_lag(dy, 1),
                         -_lag(dy, 2)] + [_lag(increments(w1 ** i), 1) for i in range(2, 6)])
    c = np.linalg.lstsq(np.column_stack([w1 ** i for i in range(2, 6)]), w2 - w1, rcond=None)[0]
    return H, dy, np.concatenate((TRUTH.theta_linear, c))


# --- RGIA's equations ------------------------------------------------------------------


def test_rho_and_mu_follow_eq18():
    k = np.arange(1, 50)
    assert np.allclose(convergence_factor(k, 0.7), (k + 1.0) ** -0.7)
    assert np.allclose(forgetting_factor(k, 0.7), (k / (k + 1.0)) ** -0.7 * (1 - (k + 1.0) ** -0.7))
    assert np.allclose(forgetting_factor(k, 1.0), 1.0)  # ξ/ξ0 = 1: no forgetting
    assert np.all(forgetting_factor(k, 0.5) < 1.0)


def test_one_rgia_step_by_hand():
    """θ(0) = 0, P(0) = I, γ(0) = 0.01, h = (1, 2), z = 1, ξ/ξ0 = 1/2, k = 1:
    ρ = 2^(−1/2), μ = ρ(0)/ρ(1)·(1 − ρ(1)) = √2 − 1, e = 1, γ = 0.01 + ρ(1 − 0.01),
    K = h/(5 + μγ), θ = K; eq. 13 with this K is (1/μ)(I − K hᵀ) = (I − hhᵀ/(5 + μγ))/μ."""
    state = RGIAState(np.zeros(2), np.eye(2), 0.01)
    h = np.array([1.0, 2.0])
    e = rgia_step(state, h, 1.0, 0.5)
    mu, gamma = np.sqrt(2) - 1, 0.01 + 0.99 / np.sqrt(2)
    denominator = 5 + mu * gamma
    assert e == 1.0 and state.k == 1
    assert state.gamma == pytest.approx(gamma, rel=1e-15)
    assert np.allclose(state.theta, h / denominator, rtol=1e-14, atol=0)
    assert np.allclose(state.P, (np.eye(2) - np.outer(h, h) / denominator) / mu, rtol=1e-13, atol=1e-15)


def test_rgia_meets_the_stopping_rule_on_an_exact_regression():
    """Generic RGIA with the paper's start on z = hᵀθ (fixed random regressors): the a-priori
    error falls below ε = 1e-8 on two consecutive steps at step 48 (the prior P(0) = 1e6·I
    on θ(0) = 0.01·1 fades as 1/k)."""
    rng = np.random.default_rng(3)
    theta = np.array([0.7, -1.2, 0.3, 2.0])
    state = RGIAState.initial(4)
    previous, steps = np.inf, None
    for k in range(1, 200):
        h = rng.normal(size=4)
        e = rgia_step(state, h, h @ theta, 1.0)
        if np.hypot(previous, e) < 1e-8:
            steps = k
            break
        previous = e
    assert steps is not None and steps < 60
    assert np.allclose(state.theta, theta, atol=1e-8)


def test_key_term_regression_is_exact_at_the_true_parameters():
    """Eq. 10/15 with ŵ from eq. 19–20 reproduces Δy of an L1 → polynomial → L2 sandwich to
    rounding, for the stage's orders and for other orders with delays q1 = 2, q2 = 1."""
    u = design("degenerated", {}, 30000.0).samples
    cases = [
        (SandwichOrders(poly_order=3), TRUTH.l1, TRUTH.l2, np.array([1.0, 0.05, -0.002])),
        (SandwichOrders(n1a=1, n1b=2, n2a=3, n2b=3, q1=2, q2=1, poly_order=3),
         LTIModel((0, 0, 0, 0.5, 0.2), (1, -0.5)), LTIModel((0, 0, 1, 0.3, -0.1), (1, -0.5, 0.1, 0.02)),
         np.array([1.0, 0.05, -0.002])),
    ]
    for orders, l1, l2, poly in cases:
        y = simulate_sandwich(l1, poly, l2, u)
        theta = orders.pack(l1, l2, poly)
        online, dy = OnlineRegressor(orders, increments(u), increments(y)), increments(y)
        errors = []
        for k in range(len(u)):
            online.estimate(k, theta)
            errors.append(dy[k] - online.regressor(k) @ theta)
        assert np.max(np.abs(errors)) < 1e-12 * np.max(np.abs(y))


# --- normalisation ----------------------------------------------------------------------


def test_normalise_truth_gives_the_identified_normalisation():
    assert TRUTH.gain == pytest.approx(4.359 * 0.7)
    assert TRUTH.l1.b == pytest.approx((0.0, 0.245 * 4.359 * 0.7))
    assert TRUTH.l1.a == (1.0, -0.6, -0.084) and TRUTH.l2.a == (1.0, -0.69, 0.22)
    assert TRUTH.l2.b == (0.0, 1.0, -0.17)
    assert np.allclose(TRUTH.theta_linear, [0.245 * 3.0513, -0.6, -0.084, -0.17, -0.69, 0.22])
    # with b21 ≠ 1 the chain is unchanged: L2(s·L1 u) = L̂2(L̂1 u)
    n = normalise_truth([0, 0.5], [1, -0.3], [0, 2.0, 0.4], [1, -0.5], h_slope=3.0,
                        orders=SandwichOrders(n1a=1, n2a=1))
    u = np.sin(np.arange(300) / 7.0)
    original = LTIModel((0, 2.0, 0.4), (1, -0.5)).simulate(3.0 * LTIModel((0, 0.5), (1, -0.3)).simulate(u))
    assert n.l2.b[1] == 1.0 and n.gain == 6.0
    assert np.allclose(simulate_sandwich(n.l1, np.array([1.0]), n.l2, u), original, atol=1e-12)


# --- NLS machinery ----------------------------------------------------------------------


def test_nls_jacobian_matches_finite_differences():
    u = design("degenerated", {}, 30000.0).samples[:300]
    for orders in (SandwichOrders(), SandwichOrders(n1a=3, n1b=2, n2a=1, n2b=3, q1=1, q2=2, poly_order=4)):
        theta = np.random.default_rng(1).normal(0, 0.2, orders.n_params)
        theta[: orders.n1b] = 0.7
        theta[-(orders.poly_order - 1):] *= 1e-3
        _, jac = simulation_and_jacobian(orders, theta, u)
        numeric = np.empty_like(jac)
        for i in range(len(theta)):
            d = np.zeros_like(theta)
            d[i] = 1e-7 * max(1.0, abs(theta[i]))
            numeric[:, i] = (simulation_and_jacobian(orders, theta + d, u)[0]
                             - simulation_and_jacobian(orders, theta - d, u)[0]) / (2 * d[i])
        assert np.max(np.abs(jac - numeric)) < 1e-7 * np.max(np.abs(jac))


def test_own_model_class_nls_recovers_it_rgia_does_not():
    """Noise-free data from L̂1 = normalised stage L1, p = w1 + 0.05 w1², L̂2 = stage L2.
    NLS recovers θ to 1e-6. RGIA (paper's start, 20 passes) does not: it drifts along
    a11 ≈ b22 (measured 2.29 and 2.33 after 20 passes; true −0.6, −0.17) — the regressors −Δŵ1(k−2) and
    Δŵ2(k−2) are nearly collinear when p is nearly linear over the record."""
    u = design("degenerated", {}, 30000.0).samples
    poly = np.array([1.0, 0.05])
    y = simulate_sandwich(TRUTH.l1, poly, TRUTH.l2, u)
    theta = np.concatenate((TRUTH.theta_linear, [0.05]))
    nls = DegenerateSandwichNLS(poly_order=2).fit(u, y)
    assert nls.converged_
    assert np.allclose(nls.theta_, theta, atol=1e-6)
    with pytest.warns(ConvergenceWarning):
        rgia = DegenerateSandwichRGIA(poly_order=2).fit(u, y)
    assert np.max(np.abs(rgia.theta_ - theta)) > 0.5
    assert abs(rgia.theta_[1] - rgia.theta_[3]) < 0.15


# --- on the plant ----------------------------------------------------------------------


def test_rgia_on_noise_free_positions(fits, record):
    """Measured: 20 passes = 14000 steps, ε = 1e-8 not met (the paper: 387 steps). No θ of
    this model can meet it here: with the *true* intermediate signals the best equation
    error is 1.3e-5 µm RMS, the order-5 polynomial's misfit of the Bouc–Wen branch. RGIA's
    a-priori error over the last pass: 1.27e-4 µm RMS (Δy: 4.9e-2). b11 = 0.74891 vs
    0.74757 (0.18 %); the denominators are not found (next test)."""
    rgia = fits["rgia", "position"]
    assert not rgia.converged_ and rgia.n_iter_ == 20 * 700 and rgia.n_passes_ == 20
    H, dy, _ = oracle_equation(record, "position")
    best = np.linalg.lstsq(H, dy, rcond=None)[0]
    assert rms(dy - H @ best) > 1e-6 > 1e-8
    last_pass = rgia.error_trace_[-700:]
    assert rms(last_pass) < 3e-3 * rms(dy)
    assert rgia.theta_[0] == pytest.approx(TRUTH.theta_linear[0], rel=0.005)
    with pytest.warns(ConvergenceWarning, match="tol"):
        DegenerateSandwichRGIA(max_passes=1).fit(record["applied"], record["position"])


def test_degenerated_record_does_not_fix_the_l1_l2_split(fits, record):
    """Documents the issue "the degenerated record alone can fit to the noise floor with
    wrong L1/L2 coefficients" — here even without noise. The true L1/L2 with the best
    order-5 polynomial of the true branch leave 1.33 nm RMS free-run error; NLS finds
    0.30 nm with L̂1 poles (0.68, 0.20), L̂2 poles (0.978, 0.201) and an L̂2 zero at 0.977
    (true: 0.717, −0.117; 0.345 ± 0.318j; zero 0.17) — a pole–zero pair that cancels in
    a linear chain and only weakly across the nearly linear branch (slope 1 → 1.4 over
    the record). RGIA ends on the same kind of valley (a11 = 0.75 ≈ b22 = 0.84)."""
    nls, rgia = fits["nls", "position"], fits["rgia", "position"]
    _, _, theta_true = oracle_equation(record, "position")
    l1, l2, poly = SandwichOrders().unpack(theta_true)
    structure_floor = rms(simulate_sandwich(l1, poly, l2, record["applied"]) - record["position"])
    assert structure_floor > 1e-3
    assert rms(nls.error_trace_) < 0.5 * structure_floor
    for fitted in (nls, rgia):
        assert np.max(np.abs(fitted.theta_[1:6] - TRUTH.theta_linear[1:6])) > 0.3
    poles, zero = np.roots(nls.l2_.a), np.roots(np.trim_zeros(np.asarray(nls.l2_.b), "f"))
    assert np.min(np.abs(poles - zero[0])) < 0.01
    assert abs(rgia.theta_[1] - rgia.theta_[3]) < 0.15  # a11 ≈ b22: L̂1's pole at the L̂2 zero


def test_measured_record_fits_to_the_noise_floor_with_wrong_coefficients(fits, record):
    """On x.measured (2 nm noise, 16-bit ADC): NLS free-run error 1.968 nm RMS against a
    noise of 1.976 nm RMS, with b22 = −0.98 (true −0.17), a1 = (−0.88, 0.13). Eq. 10's
    equation error is biased by the noise before any estimation of ŵ: with the *true*
    intermediate signals its least squares gives a21 = +0.51 (true −0.69) at 2.42e-3 µm
    RMS, below the true θ's 4.24e-3. RGIA's last-pass error (3.7e-3) is below it too."""
    nls, rgia = fits["nls", "measured"], fits["rgia", "measured"]
    noise = rms(record["measured"] - record["position"])
    assert rms(nls.error_trace_) <= 1.001 * noise
    assert abs(nls.theta_[3] - (-0.17)) > 0.5
    H, dy, theta_true = oracle_equation(record, "measured")
    best = np.linalg.lstsq(H, dy, rcond=None)[0]
    at_truth = rms(dy - H @ theta_true)
    assert rms(dy - H @ best) < 0.7 * at_truth and best[4] > 0.0
    assert rms(rgia.error_trace_[-700:]) < at_truth
    assert np.all(np.abs(np.roots(rgia.l1_.a)) < 1.0)


def test_nls_is_closer_than_rgia(fits, record):
    """Free run on the record (µm RMS): NLS 3.0e-4 / 2.0e-3 (positions / measured), RGIA
    0.13 / 0.86. Distance of the L̂1 denominator to the truth: NLS 0.36 / 0.35, RGIA
    1.35 / 0.73. L̂2's is not better with NLS on positions (0.49 vs RGIA 0.37)."""
    truth_a1 = np.asarray(TRUTH.l1.a[1:])
    for output in ("position", "measured"):
        nls, rgia = fits["nls", output], fits["rgia", output]
        free = {name: rms(f.simulate_degenerate(record["applied"]) - record[output])
                for name, f in (("nls", nls), ("rgia", rgia))}
        assert free["nls"] < 0.01 * free["rgia"]
        distance = {name: np.linalg.norm(np.asarray(f.l1_.a[1:]) - truth_a1) for name, f in (("nls", nls), ("rgia", rgia))}
        assert distance["nls"] < distance["rgia"]


def test_w1_reconstruction(fits, record):
    """corr(ŵ1, w1) ≥ 0.99999 for both estimators on both records — the ramp makes it so
    whatever L̂1 is. Informative: corr(Δŵ1, Δw1) NLS 0.963 / 0.964, RGIA 0.40 / 0.77, and
    the gain ŵ1/w1 (truth 3.05): NLS 3.80 / 3.84, RGIA 0.58 / 1.22."""
    w1 = record["w1"]
    for (name, output), fitted in fits.items():
        w1_hat = fitted.l1_.simulate(record["applied"])
        assert np.corrcoef(w1_hat, w1)[0, 1] > 0.9999
        if name == "nls":
            assert np.corrcoef(np.diff(w1_hat), np.diff(w1))[0, 1] > 0.95
            assert np.dot(w1_hat, w1) / np.dot(w1, w1) == pytest.approx(TRUTH.gain, rel=0.3)


def test_free_run_rms_of_the_step1_model(fits, record):
    """L̂1 → p̂ → L̂2 on the degenerated record, against the output it was fitted on (µm):
    NLS 3.04e-4 (positions) and 1.968e-3 (measured; 3.5e-4 against the positions);
    RGIA 0.133 and 0.859."""
    u = record["applied"]
    limits = {("nls", "position"): 5e-4, ("nls", "measured"): 2.0e-3,
              ("rgia", "position"): 0.2, ("rgia", "measured"): 1.0}
    for key, limit in limits.items():
        assert rms(fits[key].simulate_degenerate(u) - record[key[1]]) < limit
    assert rms(fits["nls", "measured"].simulate_degenerate(u) - record["position"]) < 5e-4


def test_eq19_as_printed_diverges_on_the_noisy_record(record):
    """stable_l1=False: θ fits the first noisy samples (a12 ≈ −10 at k = 4), L̂1 turns
    unstable, ŵ1 and e grow past 1e9 within a dozen steps."""
    rgia = _fit(DegenerateSandwichRGIA, record, "measured", max_passes=1, stable_l1=False)
    assert np.max(np.abs(rgia.error_trace_[:50])) > 1e6


# --- estimator shape --------------------------------------------------------------------


@pytest.mark.parametrize("cls, field, value", [
    (DegenerateSandwichRGIA, "n1a", -1), (DegenerateSandwichRGIA, "n2b", 0),
    (DegenerateSandwichRGIA, "q2", 1.5), (DegenerateSandwichRGIA, "poly_order", 0),
    (DegenerateSandwichRGIA, "p0", 0.0), (DegenerateSandwichRGIA, "gamma0", -0.01),
    (DegenerateSandwichRGIA, "xi_ratio", 1.5), (DegenerateSandwichRGIA, "xi_ratio", 0.0),
    (DegenerateSandwichRGIA, "tol", float("nan")), (DegenerateSandwichRGIA, "max_passes", 0),
    (DegenerateSandwichRGIA, "stable_l1", 1), (DegenerateSandwichRGIA, "theta0", [0.1, 0.2]),
    (DegenerateSandwichNLS, "max_nfev", 0), (DegenerateSandwichNLS, "ftol", 0.0),
    (DegenerateSandwichNLS, "n1b", True), (DegenerateSandwichNLS, "theta0", float("inf")),
])
def test_settings_are_validated_in_fit_naming_the_field(record, cls, field, value):
    estimator = cls(**{field: value})  # __init__ only stores
    with pytest.raises(SettingsError, match=rf"{cls.__name__}\.{field}:") as error:
        estimator.fit(record["applied"], record["position"])
    assert error.value.field == field


def test_record_is_checked(record):
    u, y = record["applied"], record["position"]
    with pytest.raises(ValueError, match="same length"):
        DegenerateSandwichRGIA().fit(u, y[:-1])
    with pytest.raises(ValueError, match="non-finite"):
        DegenerateSandwichNLS().fit(np.where(np.arange(len(u)) == 5, np.nan, u), y)
    with pytest.raises(ValueError, match="at least"):
        DegenerateSandwichRGIA().fit(u[:10], y[:10])
    with pytest.raises(TypeError):
        DegenerateSandwichRGIA(5)  # keyword-only


def test_fitting_twice_gives_identical_results(record):
    for cls, settings in ((DegenerateSandwichRGIA, {"max_passes": 3}), (DegenerateSandwichNLS, {"max_nfev": 300})):
        first, second = (_fit(cls, record, "measured", **settings) for _ in range(2))
        assert np.array_equal(first.theta_trace_, second.theta_trace_)
        assert np.array_equal(first.error_trace_, second.error_trace_)
        assert first.l1_ == second.l1_ and first.l2_ == second.l2_


def test_learned_attributes(fits, record):
    fresh = DegenerateSandwichRGIA()
    assert not any(name.endswith("_") and not name.startswith("_") for name in vars(fresh))
    with pytest.raises(AttributeError, match="not fitted"):
        fresh.simulate_degenerate(record["applied"])
    orders = SandwichOrders()
    for (name, _), fitted in fits.items():
        assert fitted.theta_trace_.shape == (fitted.n_iter_, orders.n_params)
        assert fitted.poly_[0] == 1.0 and len(fitted.poly_) == 5
        assert fitted.l2_.b[:2] == (0.0, 1.0) and fitted.l1_.b[0] == 0.0
        assert isinstance(fitted.l1_, LTIModel) and isinstance(fitted.n_iter_, int)
        assert np.array_equal(fitted.theta_, fitted.theta_trace_[-1])
        w2 = polynomial(fitted.poly_, fitted.l1_.simulate(record["applied"]))
        assert np.allclose(fitted.l2_.simulate(w2), fitted.simulate_degenerate(record["applied"]))
    assert fits["rgia", "position"].error_trace_.shape == (fits["rgia", "position"].n_iter_,)
    assert fits["nls", "position"].error_trace_.shape == record["position"].shape


def test_step1_report_tabulates_both_and_the_truth(fits):
    text = step1_report(fits["rgia", "position"], fits["nls", "position"], TRUTH)
    lines = text.splitlines()
    assert lines[0].split() == ["θ", "RGIA", "NLS", "truth"]
    rows = {line.split()[0]: line.split()[1:] for line in lines[2:12]}
    assert list(rows) == SandwichOrders().names()
    assert float(rows["a21"][2]) == -0.69 and rows["c1"][2] == "—"
    assert "n_iter" in text and "False" in text
    assert "truth" not in step1_report(fits["rgia", "position"], fits["nls", "position"])
