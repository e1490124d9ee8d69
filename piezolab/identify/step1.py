"""Identification step 1 (XT §3.3, 5.1): L̂1, L̂2 and the branch polynomial from the
degenerated record, on line with RGIA and, as a check, offline by nonlinear least squares.

Both estimators fit the model of :mod:`piezolab.identify.degenerate` (key-term
normalisation: p's first-order term and b21 are 1) to a record (u, y) that starts at rest,
and expose the same learned attributes: ``l1_``, ``l2_`` (:class:`LTIModel`), ``poly_``
(coefficients of w1, w1², …, w1^p; ``poly_[0] = 1``), ``theta_`` (eq. 16's θ),
``theta_trace_``, ``error_trace_``, ``n_iter_``, ``converged_``.
"""

from __future__ import annotations

import warnings

import numpy as np

from piezolab.identify._settings import Limit, SettingsError, check_record, validate_settings
from piezolab.identify.degenerate import (
    OnlineRegressor,
    SandwichOrders,
    increments,
    simulate_sandwich,
)
from piezolab.identify.rgia import RGIAState, rgia_step

_ORDER_LIMITS = {
    "n1a": Limit("int", 0, 10), "n1b": Limit("int", 1, 10),
    "n2a": Limit("int", 0, 10), "n2b": Limit("int", 1, 10),
    "q1": Limit("int", 0, 100), "q2": Limit("int", 0, 100),
    "poly_order": Limit("int", 1, 12),
}


class ConvergenceWarning(UserWarning):
    """The stopping criterion was not met within the allowed passes or evaluations."""


class _Step1Estimator:
    """Shared part: orders, settings check, θ → models, free run."""

    _parameter_constraints: dict[str, Limit] = _ORDER_LIMITS

    @property
    def orders(self) -> SandwichOrders:
        return SandwichOrders(self.n1a, self.n1b, self.n2a, self.n2b, self.q1, self.q2, self.poly_order)

    def _check(self, u, y) -> tuple[SandwichOrders, np.ndarray, np.ndarray, np.ndarray]:
        validate_settings(self, self._parameter_constraints)
        orders = self.orders
        try:
            theta0 = np.asarray(self.theta0, dtype=np.float64)
        except (TypeError, ValueError):
            raise SettingsError(type(self).__name__, "theta0", f"must be numeric, got {self.theta0!r}",
                                "numeric") from None
        if theta0.ndim == 1 and len(theta0) != orders.n_params or theta0.ndim > 1:
            raise SettingsError(type(self).__name__, "theta0",
                                f"must be a number or {orders.n_params} values ({', '.join(orders.names())}), "
                                f"got shape {theta0.shape}", f"{orders.n_params} values")
        if not np.all(np.isfinite(theta0)):
            raise SettingsError(type(self).__name__, "theta0", f"must be finite, got {self.theta0!r}",
                                "finite")
        u, y = check_record(type(self).__name__, u, y, orders.n_params + orders.q + orders.n2a + 2)
        return orders, np.broadcast_to(theta0, (orders.n_params,)).copy(), u, y

    def _learned(self, orders: SandwichOrders, theta: np.ndarray) -> None:
        self.orders_ = orders
        self.theta_ = np.asarray(theta, dtype=np.float64).copy()
        self.theta_names_ = orders.names()
        self.l1_, self.l2_, self.poly_ = orders.unpack(self.theta_)

    def simulate_degenerate(self, u) -> np.ndarray:
        """Free run of the fitted step-1 model L̂1 → p̂ → L̂2 from rest (µm)."""
        if not hasattr(self, "theta_"):
            raise AttributeError(f"{type(self).__name__} is not fitted yet: call fit(u, y) first")
        return simulate_sandwich(self.l1_, self.poly_, self.l2_, np.asarray(u, dtype=np.float64))

    def get_params(self) -> dict:
        return {name: getattr(self, name) for name in self._settings}

    def __repr__(self) -> str:
        args = ", ".join(f"{k}={v!r}" for k, v in self.get_params().items())
        return f"{type(self).__name__}({args})"


def _l1_stable(orders: SandwichOrders, theta: np.ndarray) -> bool:
    """Poles of L̂1 inside the unit circle (checked every RGIA step, so orders ≤ 2 in closed form)."""
    a1 = orders.split(theta)[1]
    if len(a1) == 0:
        return True
    if len(a1) == 1:
        return abs(a1[0]) < 1.0
    if len(a1) == 2:  # Jury: 1 + a1 z⁻¹ + a2 z⁻² is stable iff |a2| < 1 and |a1| < 1 + a2
        return abs(a1[1]) < 1.0 and abs(a1[0]) < 1.0 + a1[1]
    return bool(np.max(np.abs(np.roots(np.concatenate(([1.0], a1))))) < 1.0)


class DegenerateSandwichRGIA(_Step1Estimator):
    """RGIA (eq. 11–14, 18) on the key-term-separated incremental model (eq. 10, 15, 16),
    with the unmeasured increments estimated on line from θ(k−1) (eq. 19–20).

    Settings (keyword-only; the paper's values as defaults, XT 5.1 — its P(0) = 1e6·I(6)
    and θ(0) = 0.01·J(1, 6) have six entries, the linear parts' count; here they take
    the size of the whole θ, 6 + p − 1):

    - ``n1a, n1b, n2a, n2b, q1, q2``: orders and delays of L1, L2 (stage: 2, 1, 2, 2, 0, 0);
    - ``poly_order`` p: order of the branch polynomial (5);
    - ``p0``, ``gamma0``, ``theta0``: P(0) = p0·I, γ(0), θ(0) = theta0·1 (1e6, 0.01, 0.01;
      ``theta0`` may also be a full θ(0) to warm-start);
    - ``xi_ratio`` ξ/ξ0 of eq. 18, in (0, 1]. The paper does not print it; the default 1
      makes μ ≡ 1 and ρ = 1/(k+1): no forgetting, γ the running mean of e². Forgetting
      does not help on ``xt-stage``: with ξ/ξ0 = 0.9 / 0.8 the noise-free record ends at
      0.18 / 0.10 µm RMS free-run error (1: 0.13 µm), the measured one with an unstable L̂1;
    - ``tol`` ε: stop when √(e(k−1)² + e(k)²) < ε (1e−8). Steps whose regressor is still
      zero (the record's first samples, before u reaches y) have e = Δy whatever θ is:
      they do not count towards the criterion, or it would stop at k = 1 — the "false
      convergence" the two-sample criterion is there to avoid;
    - ``stable_l1``: eq. 19 runs L̂1 on line; an unstable L̂1 makes ŵ1 grow without
      bound and the regressor overflows (on the noisy record within ten steps of the
      paper's start, when P(0) = 1e6·I lets θ fit the first noisy samples exactly). With
      ``stable_l1`` (default) eq. 19–20 use the latest θ whose L̂1 is stable (θ(0) until
      there is one) — the stability monitoring of recursive pseudo-linear regressions
      (Ljung & Söderström 1983, §6.6). Eq. 11–14 are unchanged. False: eq. 19 as printed;
    - ``max_passes``: the paper converged within one pass (387 of its samples); when the
      criterion is not met by the end of the record, RGIA goes over it again from rest,
      carrying θ, P, γ and k over (the intermediate estimates restart from zero, as the
      record does; e(k−1) of the criterion too), up to ``max_passes`` passes (20).

    On ``xt-stage`` the criterion is never met (no θ of this model gets the equation
    error below ~1e−5 µm there: the order-5 polynomial's misfit of the branch), and RGIA
    does not find the split of the dynamics between L1 and L2: the regressors −Δŵ1(k−2)
    and Δŵ2(k−2) are nearly collinear on a nearly linear branch, and θ drifts along
    a11 ≈ b22 (an L̂1 pole cancelling an L̂2 zero). It fails the same way on noise-free
    data of its own model class (p = w1 + 0.05 w1², the stage's L1/L2), which NLS fits
    exactly. The tests in ``tests/unit/test_identify_step1.py`` hold the figures.

    Learned: see the module docstring; ``error_trace_`` is e(k), ``theta_trace_[k−1]`` is
    θ(k), ``n_iter_`` the number of RGIA steps, ``n_passes_`` the passes started,
    ``converged_`` whether ε was met (else a :class:`ConvergenceWarning`), ``gamma_``.
    """

    _settings = ("n1a", "n1b", "n2a", "n2b", "q1", "q2", "poly_order", "p0", "gamma0",
                 "theta0", "xi_ratio", "tol", "max_passes", "stable_l1")
    _parameter_constraints = {
        **_ORDER_LIMITS,
        "p0": Limit("real", 0.0, 1e12, low_closed=False), "gamma0": Limit("real", 0.0, low_closed=False),
        "xi_ratio": Limit("real", 0.0, 1.0, low_closed=False), "tol": Limit("real", 0.0),
        "max_passes": Limit("int", 1, 10_000), "stable_l1": Limit("bool"),
    }

    def __init__(self, *, n1a: int = 2, n1b: int = 1, n2a: int = 2, n2b: int = 2, q1: int = 0,
                 q2: int = 0, poly_order: int = 5, p0: float = 1e6, gamma0: float = 0.01,
                 theta0=0.01, xi_ratio: float = 1.0, tol: float = 1e-8, max_passes: int = 20,
                 stable_l1: bool = True) -> None:
        self.n1a, self.n1b, self.n2a, self.n2b, self.q1, self.q2 = n1a, n1b, n2a, n2b, q1, q2
        self.poly_order, self.p0, self.gamma0, self.theta0 = poly_order, p0, gamma0, theta0
        self.xi_ratio, self.tol, self.max_passes, self.stable_l1 = xi_ratio, tol, max_passes, stable_l1

    def fit(self, u, y) -> "DegenerateSandwichRGIA":
        orders, theta0, u, y = self._check(u, y)
        state = RGIAState.initial(orders.n_params, p0=self.p0, gamma0=self.gamma0)
        state.theta = theta0
        online = OnlineRegressor(orders, increments(u), increments(y))
        dy = increments(y)
        thetas, errors = [], []
        converged, passes = False, 0
        for_estimates = state.theta.copy()  # θ used in eq. 19–20
        while passes < self.max_passes and not converged:
            passes += 1
            online.reset()
            previous = np.inf
            for k in range(len(u)):
                if not self.stable_l1 or _l1_stable(orders, state.theta):
                    for_estimates = state.theta
                online.estimate(k, for_estimates)  # eq. 19–20 with θ(k−1)
                h = online.regressor(k)
                e = rgia_step(state, h, dy[k], self.xi_ratio)
                if not (np.isfinite(e) and np.all(np.isfinite(state.theta))):
                    raise FloatingPointError(
                        f"DegenerateSandwichRGIA: diverged at step {len(errors) + 1} (pass {passes}, "
                        f"sample {k}): e or θ is not finite; try stable_l1=True")
                thetas.append(state.theta)
                errors.append(e)
                if not h.any():
                    previous = np.inf
                    continue
                if np.hypot(previous, e) < self.tol:
                    converged = True
                    break
                previous = e
        self.theta_trace_ = np.array(thetas)
        self.error_trace_ = np.array(errors)
        self.n_iter_, self.n_passes_, self.converged_ = len(errors), passes, converged
        self.gamma_ = state.gamma
        self._learned(orders, state.theta)
        if not converged:
            warnings.warn(f"DegenerateSandwichRGIA: √(e(k−1)² + e(k)²) < tol = {self.tol:g} not met in "
                          f"{passes} passes ({self.n_iter_} steps)", ConvergenceWarning, stacklevel=2)
        return self


def step1_report(rgia: _Step1Estimator, nls: _Step1Estimator, truth=None) -> str:
    """A plain-text table of θ from both fitted estimators (and the truth, given a
    :class:`~piezolab.identify.degenerate.NormalisedTruth`), plus their convergence."""
    names = rgia.theta_names_
    if nls.theta_names_ != names:
        raise ValueError("step1_report: rgia and nls were fitted with different orders")
    truth_theta = None if truth is None else np.asarray(truth.theta_linear)
    header = f"{'θ':<6}{'RGIA':>14}{'NLS':>14}" + (f"{'truth':>14}" if truth is not None else "")
    lines = [header, "-" * len(header)]
    for i, name in enumerate(names):
        row = f"{name:<6}{rgia.theta_[i]:>14.6g}{nls.theta_[i]:>14.6g}"
        if truth_theta is not None:
            row += f"{truth_theta[i]:>14.6g}" if i < len(truth_theta) else f"{'—':>14}"
        lines.append(row)
    lines.append("-" * len(header))
    lines.append(f"{'n_iter':<6}{rgia.n_iter_:>14d}{nls.n_iter_:>14d}")
    lines.append(f"{'conv.':<6}{str(rgia.converged_):>14}{str(nls.converged_):>14}")
    return "\n".join(lines)
