"""Joint output-error refinement of the whole sandwich L̂1, Ĥ, L̂2 (beyond XT).

XT identifies L̂1, L̂2 on the degenerated record and Ĥ on the sweep, each with the others
fixed. On ``xt-stage`` the degenerated record alone is fitted to the noise floor by wrong
linear parts (H is nearly linear on its initial branch, so only the product L2·L1 in the
excited band matters), and the two-step model inherits that error. Here all three are
adjusted together on the free-run simulation error of every identification record:

.. math::

    \\min_θ \\sum_{records} \\sum_k \\bigl(y(k) - \\hat L_2(\\hat H[\\hat L_1(u)])(k)\\bigr)^2

by Levenberg–Marquardt (:func:`~piezolab.identify.hysteresis_fit.levenberg_marquardt`;
``solver="least_squares"`` uses ``scipy.optimize.least_squares``' trust region instead).
θ holds L̂1's denominator and numerator, L̂2's denominator and numerator except b21 = 1, and Ĥ's
parameters in the sandwich normalisation — slope 1 at the origin for the families that can
rescale their input exactly (Bouc–Wen, generalised PI: the start is first rescaled,
H → H[·/s], L1 → s·L1, which leaves the sandwich unchanged); for the network, whose play
thresholds are fixed, L̂1's leading numerator coefficient is held instead, and the linear
path c (whose poles would trade places with L̂2's) is not refined. Either way the
two gains a sandwich cannot tell apart are fixed, so the problem is identifiable.

Jacobian: analytic for L̂2 (filtered lagged signals) and, where the model offers it, for
Ĥ (the network, the generalised PI); forward differences for L̂1 and Bouc–Wen. LM is the
default because ``least_squares``' trust region factorises the N × p Jacobian (SVD) at every
iteration — most of the time budget for the network — and its ``x_scale="jac"`` makes
large moves on parameters the data do not excite; LM solves the p × p normal equations
with Marquardt's scaling, under which such a parameter does not move. Bounds (Bouc–Wen's
α < 1) are enforced by projection.

Every identification record enters unweighted, from rest; a candidate whose L̂1, L̂2 or
network linear path is unstable is rejected. The network is refined for few epochs by
default (:data:`piezolab.identify.step2.REFINE_EPOCHS`): more lowers the identification
error but raises the held-out error (measured on ``xt-stage``).
"""

from __future__ import annotations

import time
from typing import Sequence

import numpy as np
from scipy.optimize import least_squares
from scipy.signal import lfilter

from piezolab.identify.hysteresis_fit import _single_blas, levenberg_marquardt
from piezolab.models.hysteresis_models import lag
from piezolab.models.lti import LTIModel
from piezolab.models.sandwich import SandwichModel

__all__ = ["normalise_sandwich", "refine_sandwich", "sandwich_rms"]

_BIG = 1e3  # residual of an unstable or overflowing candidate (rejected by the trust region)


def _first_nonzero(b) -> int:
    nz = np.flatnonzero(np.asarray(b))
    if not len(nz):
        raise ValueError("LTI numerator is all zero")
    return int(nz[0])


def normalise_sandwich(model: SandwichModel) -> SandwichModel:
    """The same sandwich with b21 = 1 checked and, if Ĥ can rescale its input, slope 1 at the origin."""
    b2 = np.asarray(model.l2.b)
    b21 = b2[_first_nonzero(b2)]
    if abs(b21 - 1.0) > 1e-12:
        raise ValueError(f"L2: the key term b21 must be normalised to 1, got {b21!r}")
    h, l1 = model.h, model.l1
    if hasattr(h, "rescaled_input"):
        s = float(h.initial_slope)
        if not np.isfinite(s) or s <= 0.0:
            raise ValueError(f"H: the initial slope must be positive to normalise, got {s!r}")
        h = h.rescaled_input(s)
        l1 = LTIModel(tuple(float(v) * s for v in l1.b), l1.a)
    return model.with_parts(l1=l1, h=h)


def sandwich_rms(model: SandwichModel, records: Sequence[tuple[np.ndarray, np.ndarray]]) -> float:
    e = np.concatenate([np.asarray(y) - model.simulate(u) for u, y in records])
    return float(np.sqrt(np.mean(e * e)))


class _Layout:
    """θ ↔ (L̂1, Ĥ, L̂2)."""

    def __init__(self, model: SandwichModel, hold_l1_gain: bool, fit_offset: bool = True,
                 hold_l1: bool = False) -> None:
        self.model = model
        self.fit_offset = fit_offset
        b1, a1 = np.asarray(model.l1.b), np.asarray(model.l1.a)
        b2, a2 = np.asarray(model.l2.b), np.asarray(model.l2.a)
        self.b1, self.b2 = b1, b2
        first1 = _first_nonzero(b1) + (1 if hold_l1_gain else 0)
        self.b1_idx = np.arange(first1, len(b1))
        self.b2_idx = np.arange(_first_nonzero(b2) + 1, len(b2))
        self.n_a1, self.n_a2 = len(a1) - 1, len(a2) - 1
        h0 = model.h._refine_vector()
        if hold_l1:  # L̂1 fixed (a family whose output does not move with L̂1 smoothly)
            self.b1_idx = np.arange(0)
            self.n_a1 = 0
        offset = [float(model.offset)] if fit_offset else []
        parts = [a1[1:1 + self.n_a1], b1[self.b1_idx], h0, a2[1:], b2[self.b2_idx], offset]
        self.a1_fixed = a1
        self.sizes = [len(p) for p in parts]
        self.theta0 = np.concatenate(parts)
        lo, hi = model.h._refine_bounds()
        n1 = self.sizes[0] + self.sizes[1]
        n2 = self.sizes[3] + self.sizes[4]
        self.lower = np.r_[np.full(n1, -np.inf), lo, np.full(n2 + len(offset), -np.inf)]
        self.upper = np.r_[np.full(n1, np.inf), hi, np.full(n2 + len(offset), np.inf)]
        self.l1_cols = np.arange(n1)
        self.h_cols = np.arange(n1, n1 + len(h0))
        self.l2_cols = np.arange(n1 + len(h0), n1 + len(h0) + n2)
        self.offset_col = n1 + len(h0) + n2 if fit_offset else None

    def unpack(self, theta):
        theta = np.asarray(theta)
        edges = np.cumsum([0, *self.sizes])
        a1, b1v, hv, a2, b2v, c = (theta[edges[i]: edges[i + 1]] for i in range(6))
        if self.n_a1 == 0 and len(self.a1_fixed) > 1:
            a1 = np.asarray(self.a1_fixed[1:], dtype=np.float64)
        b1 = self.b1.astype(np.float64).copy()
        b1[self.b1_idx] = b1v
        b2 = self.b2.astype(np.float64).copy()
        b2[self.b2_idx] = b2v
        l1 = LTIModel(tuple(map(float, b1)), (1.0, *map(float, a1)))
        l2 = LTIModel(tuple(map(float, b2)), (1.0, *map(float, a2)))
        offset = float(c[0]) if len(c) else float(self.model.offset)
        return l1, self.model.h._with_refine_vector(hv), l2, offset


def _stable(a) -> bool:
    return len(a) <= 1 or bool(np.all(np.abs(np.roots(a)) < 1.0))


@_single_blas
def refine_sandwich(model: SandwichModel, records: Sequence[tuple[np.ndarray, np.ndarray]], *,
                    max_epochs: int = 50, tol: float = 1e-4, patience: int = 3,
                    hold_l1_gain: bool | None = None, solver: str = "lm", fit_offset: bool = True,
                    hold_l1: bool = False) -> SandwichModel:
    """Refine (L̂1, Ĥ, L̂2) jointly on the free-run error of ``records`` = [(u, y), …].

    Each record starts at rest; u is the applied command (V), y the measured output (µm).
    ``hold_l1_gain`` (default: only when Ĥ cannot rescale its input) holds L̂1's leading
    numerator coefficient instead of Ĥ's slope. ``fit_offset``: the sensor offset c is a
    parameter too (∂ŷ/∂c = 1), started at the model's. ``hold_l1``: L̂1 is not refined
    (for a family whose output is piecewise constant in L̂1's coefficients). Returns the refined model; its
    ``fitted_on`` records the RMS error before and after, the evaluations and the time.
    """
    if solver not in ("lm", "least_squares"):
        raise ValueError(f"solver: must be 'lm' or 'least_squares', got {solver!r}")
    start_time = time.perf_counter()
    records = [(np.asarray(u, dtype=np.float64), np.asarray(y, dtype=np.float64)) for u, y in records]
    if not records:
        raise ValueError("records: at least one (u, y) record is required")
    if hold_l1_gain is None:
        hold_l1_gain = not hasattr(model.h, "rescaled_input")
    model = normalise_sandwich(model)
    layout = _Layout(model, hold_l1_gain, fit_offset, hold_l1)
    y_all = np.concatenate([y for _, y in records])
    cache: dict[bytes, tuple] = {}

    def simulate(theta):
        key = np.asarray(theta).tobytes()
        if key in cache:
            return cache[key]
        l1, h, l2, offset = layout.unpack(theta)
        if not (_stable(l1.a) and _stable(l2.a) and getattr(h, "stable", True)):
            out = (None, l1, h, l2, offset)
        else:
            sims = []
            for u, _ in records:
                w1 = l1.simulate(u)
                w2 = h.simulate(w1)
                sims.append((w1, w2, l2.simulate(w2) + offset))
            out = (sims, l1, h, l2, offset)
        cache.clear()
        cache[key] = out
        return out

    def fun(theta):
        sims = simulate(theta)[0]
        if sims is None:
            return np.full(len(y_all), _BIG)
        r = np.concatenate([s[2] for s in sims]) - y_all
        return np.where(np.isfinite(r), np.clip(r, -_BIG, _BIG), _BIG)

    def jac(theta):
        sims, l1, h, l2, offset = simulate(theta)
        jac = np.zeros((len(y_all), len(theta)))
        if sims is None:
            return jac
        b2, a2 = np.asarray(l2.b), np.asarray(l2.a)
        rows = 0
        for (u, _), (w1, w2, y) in zip(records, sims):
            n = len(u)
            block = jac[rows: rows + n]
            # L̂2: y = B2/A2 w2 → ∂y/∂b2j = (z^-j/A2) w2, ∂y/∂a2i = −(z^-i/A2) y
            if layout.offset_col is not None:
                block[:, layout.offset_col] = 1.0
            y = y - offset  # L̂2's own output
            cols = [-lag(y, i) for i in range(1, layout.n_a2 + 1)] + [lag(w2, j) for j in layout.b2_idx]
            if cols:
                block[:, layout.l2_cols] = lfilter([1.0], a2, np.column_stack(cols), axis=0)
            # Ĥ: analytic when offered, else forward differences
            hj = h._simulate_jacobian(w1, then=(b2, a2))
            hv = theta[layout.h_cols]
            if hj is not None:
                block[:, layout.h_cols] = hj[1]
            else:
                diffs = []
                for c in range(len(hv)):
                    step = 1e-7 * max(abs(hv[c]), 1e-3)
                    hp = hv.copy()
                    hp[c] += step
                    diffs.append((h._with_refine_vector(hp).simulate(w1) - w2) / step)
                block[:, layout.h_cols] = lfilter(b2, a2, np.column_stack(diffs), axis=0)
            # L̂1: forward differences through Ĥ and L̂2
            for i in layout.l1_cols:
                step = 1e-7 * max(abs(theta[i]), 1e-3)
                tp = np.array(theta, dtype=np.float64)
                tp[i] += step
                l1p = layout.unpack(tp)[0]
                block[:, i] = (l2.simulate(h.simulate(l1p.simulate(u))) - y) / step
            rows += n
        return jac

    theta0 = np.clip(layout.theta0, layout.lower, layout.upper)

    def lm_fun(theta, jacobian):
        r = -fun(theta)
        return (r, jac(theta)) if jacobian else r

    if solver == "lm":
        result = levenberg_marquardt(lm_fun, theta0, max_epochs=max_epochs, tol=tol, patience=patience,
                                     lower=layout.lower, upper=layout.upper, mu=1e-2)
        theta, epochs, reason = result.p, result.n_epochs, result.stop_reason
        mse0, mse1 = result.mse_trace[0], result.mse_trace[-1]
    else:
        mse0 = float(np.mean(fun(theta0) ** 2))
        sol = least_squares(fun, theta0, jac=jac, bounds=(layout.lower, layout.upper), method="trf",
                            x_scale="jac", max_nfev=max_epochs, ftol=tol * 1e-2)
        theta, epochs, reason = sol.x, int(sol.nfev), f"status {sol.status}"
        mse1 = float(np.mean(fun(theta) ** 2))
        if mse1 > mse0:
            theta, mse1 = theta0, mse0
    l1, h, l2, offset = layout.unpack(theta)
    rms_before, rms_after = float(np.sqrt(mse0)), float(np.sqrt(mse1))
    info = {
        "refined": True, "n_records": len(records), "n_samples": int(len(y_all)), "rms_before": rms_before,
        "rms_after": rms_after, "solver": solver, "epochs": int(epochs), "stop_reason": reason,
        "hold_l1_gain": bool(hold_l1_gain), "seconds": time.perf_counter() - start_time,
        "start": (model.fitted_on or {}).get("start"),
    }
    info["offset_fitted"] = bool(fit_offset)
    return SandwichModel(l1, h, l2, model.h_inverse, info, offset)
