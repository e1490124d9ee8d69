"""Offline check on RGIA: step 1's model fitted to the whole record by nonlinear least
squares on the simulation error (scipy.optimize.least_squares).

The Jacobian of the free run ŷ = L̂2[p(L̂1 u)] is exact, from sensitivity filters
(A1 = 1 + Σ a1i z⁻ⁱ, B1 = Σ b1j z^−(q1+j), A2, B2 likewise, p′ the polynomial's slope)::

    ∂ŷ/∂b1j = (B2/A2)[p′(ŵ1) · z^−(q1+j)/A1 · u]     ∂ŷ/∂a1i = −(B2/A2)[p′(ŵ1) · z⁻ⁱ/A1 · ŵ1]
    ∂ŷ/∂b2j = z^−(q2+j)/A2 · ŵ2   (j ≥ 2)             ∂ŷ/∂a2i = −z⁻ⁱ/A2 · ŷ
    ∂ŷ/∂c_i = (B2/A2)[ŵ1^(i+1)]
"""

from __future__ import annotations

import warnings

import numpy as np
from scipy.optimize import least_squares
from scipy.signal import lfilter

from piezolab.identify._settings import Limit
from piezolab.identify.degenerate import SandwichOrders, polynomial
from piezolab.identify.step1 import _ORDER_LIMITS, ConvergenceWarning, _Step1Estimator


def _delayed(x: np.ndarray, d: int) -> np.ndarray:
    return np.concatenate((np.zeros(d), x[: len(x) - d])) if d else x


def simulation_and_jacobian(orders: SandwichOrders, theta: np.ndarray, u: np.ndarray
                            ) -> tuple[np.ndarray, np.ndarray]:
    """(ŷ, ∂ŷ/∂θ) of the free run from rest; the Jacobian has one column per θ entry."""
    b1, a1, b2, a2, c = orders.split(theta)
    l1, l2, poly = orders.unpack(theta)
    A1, A2, B2 = np.asarray(l1.a), np.asarray(l2.a), np.asarray(l2.b)
    w1 = l1.simulate(u)
    w2 = polynomial(poly, w1)
    y = lfilter(B2, A2, w2)
    slope = np.polyval(np.arange(len(poly), 0, -1) * poly[::-1], w1)  # p′(ŵ1)
    u_f, w1_f = lfilter([1.0], A1, u), lfilter([1.0], A1, w1)
    inner = [slope * _delayed(u_f, orders.q1 + j) for j in range(1, orders.n1b + 1)]
    inner += [-slope * _delayed(w1_f, i) for i in range(1, orders.n1a + 1)]
    inner += [w1 ** (i + 1) for i in range(1, orders.poly_order)]
    through_l2 = lfilter(B2, A2, np.column_stack(inner), axis=0) if inner else np.zeros((len(u), 0))
    n_l1 = orders.n1b + orders.n1a
    w2_f, y_f = lfilter([1.0], A2, w2), lfilter([1.0], A2, y)
    cols_b2 = [_delayed(w2_f, orders.q2 + j) for j in range(2, orders.n2b + 1)]
    cols_a2 = [-_delayed(y_f, i) for i in range(1, orders.n2a + 1)]
    jac = np.column_stack([through_l2[:, :n_l1], *cols_b2, *cols_a2, through_l2[:, n_l1:]]
                          ) if len(theta) else np.zeros((len(u), 0))
    return y, jac


class DegenerateSandwichNLS(_Step1Estimator):
    """Nonlinear least squares on the **simulation (output) error** y(k) − ŷ(k),
    ŷ = L̂2(p̂(L̂1 u)) from rest, over the whole record.

    Why simulation error: the sensor noise of ``xt-stage`` is white and additive on y, so
    at the true θ the output error is that noise, and its least squares is the maximum-
    likelihood estimate. The equation error of eq. 10 has the measured Δy(k−i) inside the
    regressor (errors in the variables: biased under noise) and, with the intermediate
    signals recomputed from θ, defines RGIA's pseudo-linear fixed point rather than the
    minimum of a cost. Levels, not increments, are fitted: differencing would colour the
    white noise. Well-posed in this sense is not well-conditioned: on the degenerated
    record the split of the dynamics between L1 and L2 is nearly unobservable (tests).

    Settings: the orders as for :class:`DegenerateSandwichRGIA`; ``theta0`` the start
    (default 0.01·1, RGIA's θ(0), so that the check does not lean on RGIA's answer; a
    full θ also accepted); ``max_nfev``, ``ftol``, ``xtol`` of least_squares (method
    "trf", x_scale "jac", exact Jacobian). Learned as RGIA, with ``theta_trace_`` the
    iterates (one row per trust-region iteration), ``error_trace_`` the final simulation
    error y − ŷ per sample, ``n_iter_`` the iterations, ``nfev_``, ``cost_`` (½Σ error²)
    and ``converged_`` (a tolerance met before ``max_nfev``).
    """

    _settings = ("n1a", "n1b", "n2a", "n2b", "q1", "q2", "poly_order", "theta0", "max_nfev",
                 "ftol", "xtol")
    _parameter_constraints = {
        **_ORDER_LIMITS,
        "max_nfev": Limit("int", 1, 10_000_000),
        "ftol": Limit("real", 0.0, 1.0, low_closed=False), "xtol": Limit("real", 0.0, 1.0, low_closed=False),
    }

    def __init__(self, *, n1a: int = 2, n1b: int = 1, n2a: int = 2, n2b: int = 2, q1: int = 0,
                 q2: int = 0, poly_order: int = 5, theta0=0.01, max_nfev: int = 20_000,
                 ftol: float = 1e-12, xtol: float = 1e-12) -> None:
        self.n1a, self.n1b, self.n2a, self.n2b, self.q1, self.q2 = n1a, n1b, n2a, n2b, q1, q2
        self.poly_order, self.theta0 = poly_order, theta0
        self.max_nfev, self.ftol, self.xtol = max_nfev, ftol, xtol

    def fit(self, u, y) -> "DegenerateSandwichNLS":
        orders, theta0, u, y = self._check(u, y)
        big = 1e3 * (np.max(np.abs(y)) + 1.0)
        cache: dict[bytes, tuple[np.ndarray, np.ndarray]] = {}

        def evaluate(theta: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
            key = theta.tobytes()
            if key not in cache:
                cache.clear()
                with np.errstate(over="ignore", invalid="ignore"):
                    y_hat, jac = simulation_and_jacobian(orders, theta, u)
                # an unstable trial point gives inf/NaN: a large finite residual turns it away
                residual = np.nan_to_num(np.clip(y_hat - y, -big, big), nan=big)
                cache[key] = residual, np.nan_to_num(jac, nan=0.0, posinf=0.0, neginf=0.0)
            return cache[key]

        trace: list[np.ndarray] = []
        result = least_squares(lambda t: evaluate(t)[0], theta0, jac=lambda t: evaluate(t)[1],
                               method="trf", x_scale="jac", max_nfev=self.max_nfev, ftol=self.ftol,
                               xtol=self.xtol, gtol=1e-15,
                               callback=lambda x: trace.append(np.array(x, dtype=np.float64)))
        self.theta_trace_ = np.array(trace).reshape(-1, orders.n_params)
        self.error_trace_ = -result.fun
        self.n_iter_, self.nfev_, self.cost_ = len(trace), int(result.nfev), float(result.cost)
        self.converged_ = bool(result.status > 0)
        self._learned(orders, result.x)
        if not self.converged_:
            warnings.warn(f"DegenerateSandwichNLS: {result.message}", ConvergenceWarning, stacklevel=2)
        return self
