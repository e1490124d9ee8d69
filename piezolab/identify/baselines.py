"""Baseline identification methods XT compares its sandwich model with (§5.1).

Both are estimators of scikit-learn's shape: ``__init__`` only stores keyword-only
settings, ``fit(u, y)`` validates them against the class's ``_parameter_constraints``
table, learns and returns ``self``; learned attributes end in ``_`` and ``model_`` is the
fitted model (JSON-serialisable, with ``fitted_on`` = data size and settings).

- :class:`PIEstimator` — Prandtl–Ishlinskii model u → y, 200 play operators with
  weights by recursive least squares, as XT §5.1.
- :class:`ARXEstimator` — ARX(na, nb, nk) with a constant term by least squares.

Both models are simulated in free run from rest (u = y = 0 before sample 0, as every
plant record starts), and the fits assume the same.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from scipy.optimize import nnls

from piezolab.hysteresis import play
from piezolab.identify._settings import NotFittedError
from piezolab.models.arx import ARXModel
from piezolab.models.pi import PIModel

__all__ = ["ARXEstimator", "NotFittedError", "PIEstimator", "rls"]

INF = math.inf




def rls(phi: np.ndarray, y: np.ndarray, *, p0: float = 1e6, forgetting: float = 1.0) -> np.ndarray:
    """Recursive least squares over the rows of ``phi``: θ minimising Σ λ^(n−k) e(k)².

    .. math::

        K = \\frac{P h}{\\lambda + h^T P h},\\quad \\theta \\leftarrow \\theta + K (y - h^T\\theta),
        \\quad P \\leftarrow (P - K h^T P)/\\lambda

    with θ(0) = 0, P(0) = p0·I. With λ = 1 and a large p0 it converges to the batch
    least-squares solution (XT §5.1 estimates the PI weights this way).
    """
    n, m = phi.shape
    theta = np.zeros(m)
    p = np.eye(m) * p0
    for k in range(n):
        h = phi[k]
        ph = p @ h
        gain = ph / (forgetting + h @ ph)
        theta += gain * (y[k] - h @ theta)
        p -= np.outer(gain, ph)
        if forgetting != 1.0:
            p /= forgetting
        p = 0.5 * (p + p.T)  # keep P symmetric against rounding
    return theta


# ------------------------------------------------------------------ shared estimator part


class _Estimator:
    """Settings table, validation, ``get_params``, the not-fitted guard and ``simulate``."""

    # name -> ("int", low, high) | ("real", low, high, low_open) | ("options", (...)) | ("real_or_none", ...)
    _parameter_constraints: dict[str, tuple] = {}

    def get_params(self) -> dict[str, Any]:
        return {name: getattr(self, name) for name in self._parameter_constraints}

    def __repr__(self) -> str:
        args = ", ".join(f"{k}={v!r}" for k, v in self.get_params().items())
        return f"{type(self).__name__}({args})"

    def _validate_params(self) -> None:
        where = type(self).__name__
        for name, rule in self._parameter_constraints.items():
            value, kind = getattr(self, name), rule[0]
            if kind == "options":
                if value not in rule[1]:
                    raise ValueError(f"{where}.{name}: must be one of {list(rule[1])}, got {value!r}")
                continue
            if kind.endswith("_or_none") and value is None:
                continue
            low, high = rule[1], rule[2]
            if kind.startswith("int"):
                ok = isinstance(value, (int, np.integer)) and not isinstance(value, bool)
                what = "an integer"
            else:
                ok = isinstance(value, (int, float, np.number)) and not isinstance(value, bool)
                ok = ok and math.isfinite(value)
                what = "a finite number"
            low_open = len(rule) > 3 and rule[3]
            if ok:
                ok = (value > low if low_open else value >= low) and value <= high
            if not ok:
                interval = f"{'(' if low_open else '['}{low:g}, {high:g}{']' if high != INF else ')'}"
                raise ValueError(f"{where}.{name}: must be {what} in {interval}, got {value!r}")

    @staticmethod
    def _check_data(u, y, min_samples: int) -> tuple[np.ndarray, np.ndarray]:
        u, y = np.asarray(u, dtype=np.float64), np.asarray(y, dtype=np.float64)
        if u.ndim != 1 or y.ndim != 1 or u.shape != y.shape:
            raise ValueError(f"u, y: two 1-D records of equal length are required, got {u.shape} and {y.shape}")
        if not (np.all(np.isfinite(u)) and np.all(np.isfinite(y))):
            raise ValueError("u, y: samples must be finite")
        if u.shape[0] < min_samples:
            raise ValueError(f"u, y: at least {min_samples} samples are required, got {u.shape[0]}")
        return u, y

    def _fitted_on(self, n_samples: int, **extra: Any) -> dict[str, Any]:
        return {"estimator": type(self).__name__, "n_samples": int(n_samples), "settings": self.get_params(), **extra}

    def simulate(self, u) -> np.ndarray:
        """Free-run output of the fitted model for the command path ``u``."""
        if not hasattr(self, "model_"):
            raise NotFittedError(f"This {type(self).__name__} is not fitted yet: call fit(u, y) first")
        return self.model_.simulate(u)


# ------------------------------------------------------------------ Prandtl–Ishlinskii


class PIEstimator(_Estimator):
    """Prandtl–Ishlinskii model u → y by least squares on play-operator outputs (XT §5.1).

    Model: y(k) = b + Σᵢ wᵢ F_{rᵢ}[u](k), plays from rest. The thresholds are spread
    evenly from 0 up to half the peak-to-peak span of the fit input:

        rᵢ = i·R/n,  i = 0 … n−1,   R = ``max_threshold`` or (max u − min u)/2

    so r₀ = 0 is the linear term, and R is the largest threshold whose play can still
    reverse inside the record (the classical placement; larger ones only ever follow the
    initial loading). On XT's decaying sweep the plays near R reverse only in the first,
    fastest cycles; their weights fit the sweep (presumably soaking up the plant's
    dynamic lag there, which a static PI cannot describe, XT §5.1) but do not carry over
    to the validation signal. A smaller ``max_threshold`` trades fit for generalisation
    (measured in ``tests/unit/test_baselines.py``).

    The weights and the bias enter linearly and are estimated by

    - ``"rls"`` (default, as the paper): recursive least squares, P(0) = ``p0``·I,
      forgetting factor ``forgetting``;
    - ``"lstsq"``: the batch least-squares solution RLS tends to;
    - ``"ridge"``: least squares + ``ridge_alpha``·‖w‖² (bias not penalised), which
      tames the near-collinear plays;
    - ``"nnls"``: non-negative weights (bias free), the classical condition for a
      monotone, invertible PI model.

    Learned: ``thresholds_``, ``weights_``, ``bias_``, ``model_`` (:class:`PIModel`).
    """

    _parameter_constraints = {
        "n_operators": ("int", 1, 10_000),
        "method": ("options", ("rls", "lstsq", "ridge", "nnls")),
        "max_threshold": ("real_or_none", 0.0, INF, True),
        "p0": ("real", 0.0, INF, True),
        "forgetting": ("real", 0.0, 1.0, True),
        "ridge_alpha": ("real", 0.0, INF),
    }

    def __init__(
        self,
        *,
        n_operators: int = 200,
        method: str = "rls",
        max_threshold: float | None = None,
        p0: float = 1e6,
        forgetting: float = 1.0,
        ridge_alpha: float = 1e-3,
    ) -> None:
        self.n_operators = n_operators
        self.method = method
        self.max_threshold = max_threshold
        self.p0 = p0
        self.forgetting = forgetting
        self.ridge_alpha = ridge_alpha

    def fit(self, u, y) -> "PIEstimator":
        self._validate_params()
        u, y = self._check_data(u, y, min_samples=self.n_operators + 1)
        span = 0.5 * float(np.ptp(u)) if self.max_threshold is None else float(self.max_threshold)
        if span <= 0.0:
            raise ValueError("u: the input is constant, so no play operator can be placed (set max_threshold)")
        thresholds = np.arange(self.n_operators) * (span / self.n_operators)
        phi = np.column_stack([np.ones_like(u), play(u, thresholds)])
        if self.method == "rls":
            theta = rls(phi, y, p0=self.p0, forgetting=self.forgetting)
        elif self.method == "lstsq":
            theta = np.linalg.lstsq(phi, y, rcond=None)[0]
        elif self.method == "ridge":
            penalty = self.ridge_alpha * np.eye(phi.shape[1])
            penalty[0, 0] = 0.0
            theta = np.linalg.solve(phi.T @ phi + penalty, phi.T @ y)
        else:  # nnls: split the bias into a positive and a negative column
            coef = nnls(np.column_stack([-phi[:, 0], phi]), y, maxiter=50 * phi.shape[1])[0]
            theta = np.concatenate([[coef[1] - coef[0]], coef[2:]])
        self.thresholds_ = thresholds
        self.bias_ = float(theta[0])
        self.weights_ = theta[1:]
        self.model_ = PIModel(
            tuple(map(float, thresholds)),
            tuple(map(float, self.weights_)),
            self.bias_,
            self._fitted_on(u.shape[0], max_threshold_used=span),
        )
        return self


# ------------------------------------------------------------------ ARX


class ARXEstimator(_Estimator):
    """ARX(na, nb, nk) with a constant term by least squares on the equation error.

        y(k) + a₁ y(k−1) + … + a_na y(k−na) = b₀ u(k−nk) + … + b_{nb−1} u(k−nk−nb+1) + c

    The regressors before sample 0 are the rest values 0 (as in a plant record), so the
    fit uses every sample and matches :class:`ARXModel`'s free run from rest.

    Learned: ``a_`` ([1, a₁, …]), ``b_`` (numerator with nk leading zeros), ``offset_``,
    ``model_`` (:class:`ARXModel`).
    """

    _parameter_constraints = {
        "na": ("int", 0, 100),
        "nb": ("int", 1, 100),
        "nk": ("int", 0, 100),
        "sensor_offset": ("options", (True, False)),
    }

    def __init__(self, *, na: int = 4, nb: int = 4, nk: int = 1, sensor_offset: bool = True) -> None:
        self.na = na
        self.nb = nb
        self.nk = nk
        self.sensor_offset = sensor_offset

    def fit(self, u, y) -> "ARXEstimator":
        self._validate_params()
        u, y = self._check_data(u, y, min_samples=2 * (self.na + self.nb + 1))
        n = u.shape[0]
        # The sensor's reading at rest (sample 0 of a record from rest precedes any effect of u):
        # taken off first and put back as the model's output offset, so the free run starts there.
        rest = float(y[0]) if self.sensor_offset else 0.0
        y = y - rest

        def lagged(s: np.ndarray, lag: int) -> np.ndarray:
            return np.concatenate([np.zeros(min(lag, n)), s[: n - lag]]) if lag else s

        columns = [-lagged(y, i) for i in range(1, self.na + 1)]
        columns += [lagged(u, self.nk + j) for j in range(self.nb)]
        columns.append(np.ones(n))
        theta = np.linalg.lstsq(np.column_stack(columns), y, rcond=None)[0]
        self.a_ = np.concatenate([[1.0], theta[: self.na]])
        self.b_ = np.concatenate([np.zeros(self.nk), theta[self.na : self.na + self.nb]])
        self.offset_ = float(theta[-1])
        self.model_ = ARXModel(
            tuple(map(float, self.b_)), tuple(map(float, self.a_)), self.offset_, self._fitted_on(n), rest
        )
        self.output_offset_ = rest
        return self
