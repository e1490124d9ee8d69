"""Fitted hysteresis blocks H: ŵ1 → ŵ2 of the sandwich, and their inverses (XT §3.3, 4.1).

Every model is a frozen dataclass with ``simulate(w) -> ndarray`` (free run from rest:
the path starts at 0 with every operator state 0, as a plant record does) and a JSON form
registered with :func:`~piezolab.models.base.register_model`; a round trip simulates bit for
bit the same samples (the parameters are stored as plain floats and nothing is derived
differently after loading).

=================================  ========================================================
model (registered type)            w2 = H[w1]
=================================  ========================================================
:class:`BoucWenHysteresis`         w2 = d·w1 − h, rate-independent Bouc–Wen h (PLANT.md)
  ``"bouc_wen_h"``
:class:`BoucWenInverse`            w1 = H⁻¹[w2] of the above, solved exactly per sample
  ``"bouc_wen_h_inverse"``
:class:`GeneralizedPIHysteresis`   w2 = g(v), v = p0·w1 + Σ wᵢ F_rᵢ[w1], g(v) = v + V Σ cⱼ (v/V)^(j+1)
  ``"gpi_h"``
:class:`GeneralizedPIInverse`      w1 = PI⁻¹[g⁻¹(w2)] (Kuhnen's PI inverse, Newton for g⁻¹)
  ``"gpi_h_inverse"``
:class:`ExpandedInputNNHysteresis` XT eq. 24–25: w2(k) = V3ᵀ tanh(V1ᵀ X + θ1) + cᵀ O + θ3
  ``"expanded_nn_h"``
:class:`PreisachHysteresis`        w2 = p0·w1 + Σ μ_ij s_ij[w1], ramp hysterons on a grid (Preisach)
  ``"preisach_h"``
:class:`PreisachInverse`           w1 = H⁻¹[w2] of the above, solved exactly per sample
  ``"preisach_h_inverse"``
=================================  ========================================================

The refinement of the whole sandwich (:mod:`piezolab.identify.refine`) uses three
private hooks of each forward model: ``_refine_vector()``/``_with_refine_vector(v)`` (the
parameters it adjusts, with the normalisation built in), ``_refine_bounds()`` and
``_simulate_jacobian(w1)`` (output and ∂w2/∂v, or ``None`` for finite differences), plus
``initial_slope`` / ``rescaled_input(s)`` = H[·/s] to move a slope into L1's gain.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numba import njit
from scipy.signal import lfilter

from piezolab.hysteresis import (backlash_inverse, bouc_wen_h, kp_hysterons, kp_inverse, kp_operator,
                                 pi_inverse_parameters, pi_inverse_rest, pi_operator, play, play_from_rest,
                                 poly_inverse)
from piezolab.hysteresis import poly_reach as _poly_reach
from piezolab.hysteresis import bouc_wen_increment as bouc_wen_step
from piezolab.models.base import envelope, register_model

__all__ = [
    "BoucWenHysteresis",
    "BoucWenInverse",
    "ExpandedInputNNHysteresis",
    "GeneralizedPIHysteresis",
    "GeneralizedPIInverse",
    "PreisachHysteresis",
    "PreisachInverse",
]


def _path(w, name: str = "w") -> np.ndarray:
    w = np.ascontiguousarray(w, dtype=np.float64)
    if w.ndim != 1:
        raise ValueError(f"{name}: a 1-D sampled path is required, got shape {w.shape}")
    if not np.all(np.isfinite(w)):
        raise ValueError(f"{name}: samples must be finite")
    return w


def _floats(values) -> tuple[float, ...]:
    return tuple(float(v) for v in np.ravel(values))


def _check_finite(owner: str, **values) -> None:
    for name, value in values.items():
        if not np.all(np.isfinite(np.asarray(value, dtype=np.float64))):
            raise ValueError(f"{owner}.{name}: must be finite, got {value!r}")


def _check_rest_memory(owner: str, value: float) -> None:
    if not -1.0 <= value <= 1.0:
        raise ValueError(f"{owner}.rest_memory: must be within -1…1 (a play's memory at rest lies within "
                         f"its threshold), got {value!r}")


def lag(x: np.ndarray, i: int) -> np.ndarray:
    """x(k − i) with the rest value 0 before sample 0 (rows of a 2-D array)."""
    if i == 0:
        return x
    out = np.zeros_like(x)
    out[i:] = x[: x.shape[0] - i]
    return out


# --------------------------------------------------------------------------- Bouc–Wen


@register_model("bouc_wen_h")
@dataclass(frozen=True)
class BoucWenHysteresis:
    """Rate-independent Bouc–Wen H (PLANT.md): dh = α d dw1 − β|dw1|h − γ dw1|h|, w2 = d w1 − h.

    Four parameters: h is proportional to d and an input scale is absorbed into β, γ
    (H[c·w](β, γ) = c·H[w](c·β, c·γ)), so d is the only scale. From rest the initial
    branch has slope d(1 − α) at the origin; the sandwich normalisation sets it to 1.
    """

    d: float
    alpha: float
    beta: float
    gamma: float
    fitted_on: dict[str, Any] | None = field(default=None, compare=False)

    def __post_init__(self) -> None:
        _check_finite("BoucWenHysteresis", d=self.d, alpha=self.alpha, beta=self.beta, gamma=self.gamma)

    @property
    def initial_slope(self) -> float:
        return self.d * (1.0 - self.alpha)

    def simulate(self, w1) -> np.ndarray:
        x = np.concatenate(([0.0], _path(w1, "w1")))
        return (self.d * x - bouc_wen_h(x, self.d, self.alpha, self.beta, self.gamma))[1:]

    def rescaled_input(self, s: float) -> "BoucWenHysteresis":
        """H[·/s]: the same loops for an input s times larger (slope at the origin / s)."""
        return BoucWenHysteresis(self.d / s, self.alpha, self.beta / s, self.gamma / s, self.fitted_on)

    def inverse(self) -> "BoucWenInverse":
        return BoucWenInverse(self.d, self.alpha, self.beta, self.gamma, {"inverse_of": self.to_json()["params"]})

    # refinement hooks: slope 1 at the origin, d = 1/(1 − α)
    def _refine_vector(self) -> np.ndarray:
        return np.array([self.alpha, self.beta, self.gamma])

    def _with_refine_vector(self, v) -> "BoucWenHysteresis":
        return BoucWenHysteresis(float(1.0 / (1.0 - v[0])), float(v[0]), float(v[1]), float(v[2]), self.fitted_on)

    def _refine_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        return np.array([-10.0, -np.inf, -np.inf]), np.array([0.99, np.inf, np.inf])

    def _simulate_jacobian(self, w1, then=None):
        return None

    def to_json(self) -> dict[str, Any]:
        params = {"d": float(self.d), "alpha": float(self.alpha), "beta": float(self.beta),
                  "gamma": float(self.gamma)}
        return envelope("bouc_wen_h", params, self.fitted_on)

    @classmethod
    def _from_params(cls, params: dict[str, Any], fitted_on: dict[str, Any] | None) -> "BoucWenHysteresis":
        return cls(params["d"], params["alpha"], params["beta"], params["gamma"], fitted_on)


@njit(cache=True)
def bouc_wen_inverse_increment(x, h, target, d, alpha_d, beta, gamma):
    """One sample of Ĥ⁻¹ for Bouc–Wen: the increment Δw1 with d·Δw1 − (h[Δw1] − h) = target
    (a monotone scalar equation), bracketed and solved by the Illinois variant of regula
    falsi; returns (Δw1, the new h). Shared by the block form below and the controllers'
    per-sample form (piezolab.control._stepping), so both agree bit for bit."""
    lo, f_lo = 0.0, -target
    hi = target / d
    f_hi = d * hi - (bouc_wen_step(h, hi, alpha_d, beta, gamma) - h) - target
    grow = 0
    while f_hi * f_lo > 0.0 and grow < 200:
        lo, f_lo = hi, f_hi
        hi = hi * 2.0
        f_hi = d * hi - (bouc_wen_step(h, hi, alpha_d, beta, gamma) - h) - target
        grow += 1
    side = 0
    mid = hi
    for _ in range(200):
        mid = (lo * f_hi - hi * f_lo) / (f_hi - f_lo)
        f_mid = d * mid - (bouc_wen_step(h, mid, alpha_d, beta, gamma) - h) - target
        if f_mid == 0.0 or abs(hi - lo) <= 1e-15 * (abs(x) + abs(mid) + 1e-300):
            break
        if f_mid * f_hi > 0.0:
            hi, f_hi = mid, f_mid
            if side == -1:
                f_lo *= 0.5
            side = -1
        else:
            lo, f_lo = mid, f_mid
            if side == 1:
                f_hi *= 0.5
            side = 1
    return mid, bouc_wen_step(h, mid, alpha_d, beta, gamma)


@njit(cache=True)
def _bouc_wen_inverse_kernel(w2, d, alpha_d, beta, gamma):
    """w1 with d·w1 − h[w1] = w2 sample by sample (:func:`bouc_wen_inverse_increment`)."""
    n = w2.shape[0]
    out = np.empty(n)
    x, h, v = 0.0, 0.0, 0.0  # rest: w1 = h = w2 = 0
    for k in range(n):
        target = w2[k] - v
        if target == 0.0:
            out[k] = x
            continue
        step, h = bouc_wen_inverse_increment(x, h, target, d, alpha_d, beta, gamma)
        x += step
        v = d * x - h
        out[k] = x
    return out


@register_model("bouc_wen_h_inverse")
@dataclass(frozen=True)
class BoucWenInverse:
    """Exact inverse of :class:`BoucWenHysteresis` (XT §4.1 by analysis, not by a second fit).

    Each sample solves d·Δw1 − Δh(Δw1) = Δw2 for Δw1 along the exact Bouc–Wen step (a
    monotone equation wherever the loop's slope is positive), so H[H⁻¹[v]] = v to rounding.
    """

    d: float
    alpha: float
    beta: float
    gamma: float
    fitted_on: dict[str, Any] | None = field(default=None, compare=False)

    def __post_init__(self) -> None:
        _check_finite("BoucWenInverse", d=self.d, alpha=self.alpha, beta=self.beta, gamma=self.gamma)
        if self.d <= 0.0:
            raise ValueError(f"BoucWenInverse.d: must be > 0 for an invertible loop, got {self.d!r}")

    def simulate(self, w2) -> np.ndarray:
        return _bouc_wen_inverse_kernel(_path(w2, "w2"), float(self.d), float(self.alpha * self.d),
                                        float(self.beta), float(self.gamma))

    def to_json(self) -> dict[str, Any]:
        params = {"d": float(self.d), "alpha": float(self.alpha), "beta": float(self.beta),
                  "gamma": float(self.gamma)}
        return envelope("bouc_wen_h_inverse", params, self.fitted_on)

    @classmethod
    def _from_params(cls, params: dict[str, Any], fitted_on: dict[str, Any] | None) -> "BoucWenInverse":
        return cls(params["d"], params["alpha"], params["beta"], params["gamma"], fitted_on)


# --------------------------------------------------------------------------- generalised PI


def _poly_out(v: np.ndarray, coefs, scale: float) -> np.ndarray:
    """g(v) = v + V Σ cⱼ (v/V)^(j+1), j = 1…"""
    z = v / scale
    out = v.copy()
    power = z.copy()
    for c in coefs:
        power = power * z
        out = out + scale * c * power
    return out


def _poly_slope(v: np.ndarray, coefs, scale: float) -> np.ndarray:
    z = v / scale
    out = np.ones_like(v)
    power = np.ones_like(v)
    for j, c in enumerate(coefs, start=1):
        power = power * z
        out = out + (j + 1) * c * power
    return out


@register_model("gpi_h")
@dataclass(frozen=True)
class GeneralizedPIHysteresis:
    """Play operators with a static output nonlinearity (a "generalised" PI).

    .. math::

        v(k) = p_0\\, w_1(k) + \\sum_i w_i F_{r_i}[w_1](k),\\qquad
        w_2(k) = g(v(k)) = v + V \\sum_{j\\ge1} c_j (v/V)^{j+1}

    with plays F_r (:func:`piezolab.hysteresis.play`), ``thresholds`` rᵢ > 0, ``weights``
    wᵢ ≥ 0 and ``linear`` p0 > 0 (so the PI part is invertible) and a scale V (``v_scale``)
    that keeps the coefficients cⱼ of order one. g'(0) = 1, so the slope at the origin is
    p0. g must be increasing over the outputs it is used on (:meth:`check_monotone`).

    ``rest_memory`` ρ (−1…1) is the plays' memory at rest: Fᵢ starts at ρ·rᵢ and the
    model uses Fᵢ − ρ·rᵢ, so w2 = 0 at rest whatever ρ. ρ = 0 is the demagnetised state,
    ρ = 1 a stage that came down to rest, ρ = −1 one that came up to it; a play whose
    loading and unloading thresholds differ, z ∈ [w1 − r(1+ρ), w1 + r(1−ρ)] from z = 0
    (an asymmetric PI), is exactly the play of half-width r from ρ·r, shifted by ρ·r. The
    records start from rest, so ρ is seen in every record's first rise.
    """

    thresholds: tuple[float, ...]
    weights: tuple[float, ...]
    linear: float
    coefs: tuple[float, ...]
    v_scale: float
    fitted_on: dict[str, Any] | None = field(default=None, compare=False)
    rest_memory: float = 0.0

    def __post_init__(self) -> None:
        _check_finite("GeneralizedPIHysteresis", thresholds=self.thresholds, weights=self.weights,
                      linear=self.linear, coefs=self.coefs, v_scale=self.v_scale, rest_memory=self.rest_memory)
        if len(self.thresholds) != len(self.weights):
            raise ValueError("GeneralizedPIHysteresis.weights: one weight per threshold is required")
        if self.v_scale <= 0.0:
            raise ValueError(f"GeneralizedPIHysteresis.v_scale: must be > 0, got {self.v_scale!r}")
        _check_rest_memory("GeneralizedPIHysteresis", self.rest_memory)

    def plays(self, w1) -> np.ndarray:
        """(n, m) play outputs along ``w1`` from the memory at rest, less that memory: Fᵢ − ρ·rᵢ."""
        return play_from_rest(_path(w1, "w1"), self.thresholds, self.rest_memory)

    @property
    def initial_slope(self) -> float:
        return float(self.linear)

    def pi_output(self, w1) -> np.ndarray:
        w1 = _path(w1, "w1")
        return self.linear * w1 + self.plays(w1) @ np.asarray(self.weights)

    def simulate(self, w1) -> np.ndarray:
        return _poly_out(self.pi_output(w1), self.coefs, self.v_scale)

    def check_monotone(self, v_max: float, v_min: float = 0.0, n: int = 512) -> bool:
        """g' > 0 on [v_min, v_max]: the inverse exists there."""
        return bool(np.all(_poly_slope(np.linspace(v_min, v_max, n), self.coefs, self.v_scale) > 0.0))

    def rescaled_input(self, s: float) -> "GeneralizedPIHysteresis":
        """H[·/s]: F_r[x/s] = F_{r·s}[x]/s."""
        return GeneralizedPIHysteresis(_floats(np.asarray(self.thresholds) * s),
                                       _floats(np.asarray(self.weights) / s), self.linear / s,
                                       self.coefs, self.v_scale, self.fitted_on, self.rest_memory)

    def inverse(self) -> "GeneralizedPIInverse":
        return GeneralizedPIInverse(self.thresholds, self.weights, self.linear, self.coefs, self.v_scale,
                                    {"inverse_of": self.to_json()["params"]}, self.rest_memory)

    # refinement hooks: p0 = 1 (slope 1 at the origin); weights wᵢ = qᵢ² ≥ 0 without bounds
    # (a weight NNLS set to 0 stays 0: its play is not excited by the data)
    def _refine_vector(self) -> np.ndarray:
        return np.concatenate([np.sqrt(np.maximum(self.weights, 0.0)), self.coefs])

    def _with_refine_vector(self, v) -> "GeneralizedPIHysteresis":
        m = len(self.weights)
        q = np.asarray(v[:m])
        return GeneralizedPIHysteresis(self.thresholds, _floats(q * q), 1.0, _floats(v[m:]), self.v_scale,
                                       self.fitted_on, self.rest_memory)

    def _refine_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        k = len(self.weights) + len(self.coefs)
        return np.full(k, -np.inf), np.full(k, np.inf)

    def _simulate_jacobian(self, w1, then=None):
        """(w2, ∂w2/∂v) for v = :meth:`_refine_vector`; with ``then`` = (b, a) the Jacobian
        is returned through that filter (the sandwich's L̂2)."""
        w1 = _path(w1, "w1")
        plays = self.plays(w1)
        v = self.linear * w1 + plays @ np.asarray(self.weights)
        slope = _poly_slope(v, self.coefs, self.v_scale)
        z = v / self.v_scale
        dq = 2.0 * np.sqrt(np.maximum(self.weights, 0.0))
        powers = [self.v_scale * z ** (j + 1) for j in range(1, len(self.coefs) + 1)]
        jac = np.column_stack([(slope[:, None] * plays) * dq, *powers])
        if then is not None:
            jac = lfilter(then[0], then[1], jac, axis=0)
        return _poly_out(v, self.coefs, self.v_scale), jac

    def to_json(self) -> dict[str, Any]:
        params = {"thresholds": list(self.thresholds), "weights": list(self.weights),
                  "linear": float(self.linear), "coefs": list(self.coefs), "v_scale": float(self.v_scale),
                  "rest_memory": float(self.rest_memory)}
        return envelope("gpi_h", params, self.fitted_on)

    @classmethod
    def _from_params(cls, params: dict[str, Any], fitted_on: dict[str, Any] | None) -> "GeneralizedPIHysteresis":
        # models saved before rest_memory existed were fitted from the demagnetised state
        return cls(tuple(params["thresholds"]), tuple(params["weights"]), params["linear"],
                   tuple(params["coefs"]), params["v_scale"], fitted_on, float(params.get("rest_memory", 0.0)))


def _poly_inverse(z: np.ndarray, coefs, scale: float) -> np.ndarray:
    """v with g(v) = z on g's increasing branch through 0, saturated at its ends
    (:func:`piezolab.hysteresis.poly_inverse`); :func:`poly_reach` says what it reaches."""
    return poly_inverse(z, np.asarray(coefs, dtype=np.float64), scale)


def poly_reach(coefs, scale: float) -> tuple[float, float]:
    """The outputs (lowest, highest) g's increasing branch through 0 gives."""
    return _poly_reach(np.asarray(coefs, dtype=np.float64), float(scale))


@register_model("gpi_h_inverse")
@dataclass(frozen=True)
class GeneralizedPIInverse:
    """Inverse of :class:`GeneralizedPIHysteresis`: w1 = PI⁻¹[g⁻¹(w2)] from rest.

    The PI part is inverted analytically (:func:`piezolab.hysteresis.pi_inverse_parameters`:
    the inverse of a PI operator with positive loading slopes is a PI operator, its plays
    started from the memory that matches the forward model's at rest,
    :func:`piezolab.hysteresis.pi_inverse_rest`), g by Newton's method. Exact to rounding
    where g is increasing. ``rest_memory`` is the forward model's ρ.
    """

    thresholds: tuple[float, ...]
    weights: tuple[float, ...]
    linear: float
    coefs: tuple[float, ...]
    v_scale: float
    fitted_on: dict[str, Any] | None = field(default=None, compare=False)
    rest_memory: float = 0.0

    def __post_init__(self) -> None:
        _check_rest_memory("GeneralizedPIInverse", self.rest_memory)

    def inverse_plays(self) -> tuple[np.ndarray, np.ndarray, float, np.ndarray, float]:
        """(r′, w′, p′₀, the inverse plays' memory at rest, the PI part's shift Σ wᵢ ρ rᵢ)."""
        r_inv, w_inv, p_inv = pi_inverse_parameters(self.thresholds, self.weights, self.linear)
        rest, shift = pi_inverse_rest(self.thresholds, self.weights, self.linear,
                                      self.rest_memory * np.asarray(self.thresholds, dtype=np.float64))
        return r_inv, w_inv, p_inv, rest, shift

    def simulate(self, w2) -> np.ndarray:
        r_inv, w_inv, p_inv, rest, shift = self.inverse_plays()
        v = _poly_inverse(_path(w2, "w2"), self.coefs, self.v_scale) + shift
        return pi_operator(v, r_inv, w_inv, p_inv, rest)

    def to_json(self) -> dict[str, Any]:
        params = {"thresholds": list(self.thresholds), "weights": list(self.weights),
                  "linear": float(self.linear), "coefs": list(self.coefs), "v_scale": float(self.v_scale),
                  "rest_memory": float(self.rest_memory)}
        return envelope("gpi_h_inverse", params, self.fitted_on)

    @classmethod
    def _from_params(cls, params: dict[str, Any], fitted_on: dict[str, Any] | None) -> "GeneralizedPIInverse":
        return cls(tuple(params["thresholds"]), tuple(params["weights"]), params["linear"],
                   tuple(params["coefs"]), params["v_scale"], fitted_on, float(params.get("rest_memory", 0.0)))


# --------------------------------------------------------------------------- expanded-input NN

OPERATORS = ("play", "backlash_inverse")


@register_model("expanded_nn_h")
@dataclass(frozen=True)
class ExpandedInputNNHysteresis:
    """The expanded-input-space network of XT eq. 24–25 (and, with backlash-inverse
    operators, the inverse network of XT §4.1).

    Inputs at sample k, for the input path x (ŵ1 for H, v2 for H⁻¹) and output path o:

    .. math::

        X(k) &= [x(k), …, x(k-m),\\ ψ(k), …, ψ(k-m)],\\qquad ψ = \\sum_i u_i\\, Φ_{r_i}[x] \\\\
        O(k) &= [o(k-1), …, o(k-n)] \\\\
        o(k) &= V_3^T \\tanh(V_1 \\tilde X(k) + θ_1) + c^T O(k) + θ_3

    Φ is the play operator (``operator="play"``) or the backlash inverse
    (``"backlash_inverse"``), each from rest; X̃ = (X − ``x_mean``)/``x_scale``. The
    paper's linear path V4ᵀσ2(V2ᵀO + θ2) with σ2 linear is one linear map of O, kept as
    the vector c (its θ2 merges into θ3). ``simulate`` is the free run: O is the model's
    own past output, o = (1/C(z))·f with C = 1 − Σ cᵢ z⁻ⁱ, so it is stable iff C's roots
    are inside the unit circle (:attr:`stable`).
    """

    operator: str
    thresholds: tuple[float, ...]
    op_weights: tuple[float, ...]
    m: int
    n: int
    x_mean: tuple[float, ...]
    x_scale: tuple[float, ...]
    w_hidden: tuple[tuple[float, ...], ...]  # V1: (n_hidden, 2(m+1))
    b_hidden: tuple[float, ...]  # θ1
    w_out: tuple[float, ...]  # V3
    c: tuple[float, ...]  # linear path on O
    bias: float  # θ3
    fitted_on: dict[str, Any] | None = field(default=None, compare=False)

    def __post_init__(self) -> None:
        if self.operator not in OPERATORS:
            raise ValueError(f"ExpandedInputNNHysteresis.operator: must be one of {list(OPERATORS)}, "
                             f"got {self.operator!r}")
        nx = 2 * (self.m + 1)
        if len(self.x_mean) != nx or len(self.x_scale) != nx or any(len(r) != nx for r in self.w_hidden):
            raise ValueError(f"ExpandedInputNNHysteresis: {nx} inputs expected for m = {self.m}")
        if len(self.c) != self.n:
            raise ValueError(f"ExpandedInputNNHysteresis.c: {self.n} values expected for n = {self.n}")
        _check_finite("ExpandedInputNNHysteresis", w_hidden=self.w_hidden, b_hidden=self.b_hidden,
                      w_out=self.w_out, c=self.c, bias=self.bias, op_weights=self.op_weights)

    @property
    def n_hidden(self) -> int:
        return len(self.b_hidden)

    @property
    def stable(self) -> bool:
        return bool(not self.n or np.all(np.abs(np.roots(np.r_[1.0, -np.asarray(self.c)])) < 1.0))

    def operator_outputs(self, x: np.ndarray) -> np.ndarray:
        r = np.asarray(self.thresholds)
        if self.operator == "play":
            return play(x, r)
        return backlash_inverse(x, r, 0.0, 0.0)

    def features(self, x: np.ndarray, phi: np.ndarray | None = None) -> np.ndarray:
        """Raw (unscaled) X(k) rows for the path x; ``phi`` = operator outputs if known."""
        phi = self.operator_outputs(x) if phi is None else phi
        psi = phi @ np.asarray(self.op_weights)
        return np.column_stack([lag(x, i) for i in range(self.m + 1)] + [lag(psi, i) for i in range(self.m + 1)])

    def static_part(self, x: np.ndarray, phi: np.ndarray | None = None) -> np.ndarray:
        """f(k) = V3ᵀ tanh(V1 X̃ + θ1) + θ3, the network without its linear path."""
        xs = (self.features(x, phi) - np.asarray(self.x_mean)) / np.asarray(self.x_scale)
        hidden = np.tanh(xs @ np.asarray(self.w_hidden).T + np.asarray(self.b_hidden))
        return hidden @ np.asarray(self.w_out) + self.bias

    def simulate(self, x) -> np.ndarray:
        x = _path(x, "x")
        f = self.static_part(x)
        return lfilter([1.0], np.r_[1.0, -np.asarray(self.c)], f) if self.n else f

    def predict_one_step(self, x, o) -> np.ndarray:
        """Series-parallel prediction: O from the measured output path ``o``."""
        x, o = _path(x, "x"), _path(o, "o")
        return self.static_part(x) + sum(ci * lag(o, i + 1) for i, ci in enumerate(self.c))

    # parameter vector of training and refinement: V1, θ1, V3, c, θ3, u
    def vector(self) -> np.ndarray:
        return np.concatenate([np.ravel(self.w_hidden), self.b_hidden, self.w_out, self.c, [self.bias],
                               self.op_weights])

    def with_vector(self, p) -> "ExpandedInputNNHysteresis":
        nh, nx = self.n_hidden, 2 * (self.m + 1)
        i = 0
        w = np.asarray(p[i: i + nh * nx]).reshape(nh, nx)
        i += nh * nx
        b, v, c = p[i: i + nh], p[i + nh: i + 2 * nh], p[i + 2 * nh: i + 2 * nh + self.n]
        i += 2 * nh + self.n
        return ExpandedInputNNHysteresis(
            self.operator, self.thresholds, _floats(p[i + 1:]), self.m, self.n, self.x_mean, self.x_scale,
            tuple(_floats(row) for row in w), _floats(b), _floats(v), _floats(c), float(p[i]), self.fitted_on)

    def static_jacobian(self, x: np.ndarray, phi: np.ndarray | None = None, train_op_weights: bool = True):
        """f and ∂f/∂p for p = :meth:`vector` (the c columns are left zero: they belong to O)."""
        phi = self.operator_outputs(x) if phi is None else phi
        scale = np.asarray(self.x_scale)
        xs = (self.features(x, phi) - np.asarray(self.x_mean)) / scale
        w = np.asarray(self.w_hidden)
        nh, nx = w.shape
        hidden = np.tanh(xs @ w.T + np.asarray(self.b_hidden))
        v = np.asarray(self.w_out)
        f = hidden @ v + self.bias
        dh = (1.0 - hidden * hidden) * v
        n_u = len(self.op_weights)
        jac = np.zeros((x.shape[0], nh * nx + 2 * nh + self.n + 1 + n_u))
        jac[:, : nh * nx] = (dh[:, :, None] * xs[:, None, :]).reshape(x.shape[0], -1)
        jac[:, nh * nx: nh * nx + nh] = dh
        jac[:, nh * nx + nh: nh * nx + 2 * nh] = hidden
        jac[:, nh * nx + 2 * nh + self.n] = 1.0
        if train_op_weights and n_u:
            grad = dh @ w  # ∂f/∂X̃
            col = nh * nx + 2 * nh + self.n + 1
            for j in range(self.m + 1):
                jac[:, col:] += (grad[:, self.m + 1 + j] / scale[self.m + 1 + j])[:, None] * lag(phi, j)
        return f, jac

    # refinement hooks: everything but the linear path c (which would trade poles with L2)
    def _refine_mask(self) -> np.ndarray:
        mask = np.ones(len(self.vector()), bool)
        start = self.n_hidden * 2 * (self.m + 1) + 2 * self.n_hidden
        mask[start: start + self.n] = False
        return mask

    def _refine_vector(self) -> np.ndarray:
        return self.vector()[self._refine_mask()]

    def _with_refine_vector(self, v) -> "ExpandedInputNNHysteresis":
        p = self.vector()
        p[self._refine_mask()] = v
        return self.with_vector(p)

    def _refine_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        k = int(self._refine_mask().sum())
        return np.full(k, -np.inf), np.full(k, np.inf)

    def _simulate_jacobian(self, w1, then=None):
        """(o, ∂o/∂v) for v = :meth:`_refine_vector` in free run; with ``then`` = (b, a) the
        Jacobian goes through 1/C and that filter in one pass."""
        x = _path(w1, "w1")
        f, jac = self.static_jacobian(x)
        jac = jac[:, self._refine_mask()]
        den = np.r_[1.0, -np.asarray(self.c)]
        out = lfilter([1.0], den, f) if self.n else f
        num = [1.0]
        if then is not None:
            num, den = then[0], np.convolve(then[1], den)
        if self.n or then is not None:
            jac = lfilter(num, den, jac, axis=0)
        return out, jac

    def to_json(self) -> dict[str, Any]:
        params = {
            "operator": self.operator, "thresholds": list(self.thresholds), "op_weights": list(self.op_weights),
            "m": int(self.m), "n": int(self.n), "x_mean": list(self.x_mean), "x_scale": list(self.x_scale),
            "w_hidden": [list(r) for r in self.w_hidden], "b_hidden": list(self.b_hidden),
            "w_out": list(self.w_out), "c": list(self.c), "bias": float(self.bias),
        }
        return envelope("expanded_nn_h", params, self.fitted_on)

    @classmethod
    def _from_params(cls, p: dict[str, Any], fitted_on: dict[str, Any] | None) -> "ExpandedInputNNHysteresis":
        return cls(p["operator"], tuple(p["thresholds"]), tuple(p["op_weights"]), int(p["m"]), int(p["n"]),
                   tuple(p["x_mean"]), tuple(p["x_scale"]), tuple(tuple(r) for r in p["w_hidden"]),
                   tuple(p["b_hidden"]), tuple(p["w_out"]), tuple(p["c"]), p["bias"], fitted_on)



# --------------------------------------------------------------------------- discretised Preisach


def _kp_arrays(model) -> tuple[np.ndarray, float, np.ndarray, float]:
    return (np.asarray(model.levels, dtype=np.float64), float(model.width),
            np.asarray(model.weights, dtype=np.float64), float(model.linear))


def _check_kp(owner: str, levels, width, weights, linear) -> None:
    _check_finite(owner, levels=levels, width=width, weights=weights, linear=linear)
    m = len(levels)
    if m < 1 or len(weights) != m * (m + 1) // 2:
        raise ValueError(f"{owner}.weights: one per hysteron, M(M+1)/2 = {m * (m + 1) // 2} for "
                         f"M = {m} levels, is required; got {len(weights)}")
    if not width > 0.0:
        raise ValueError(f"{owner}.width: must be > 0, got {width!r}")
    if np.any(np.diff(np.asarray(levels, dtype=np.float64)) < 0.0):
        raise ValueError(f"{owner}.levels: must be non-decreasing")


@dataclass(frozen=True)
class _PreisachGrid:
    """The parameters a discretised Preisach operator and its inverse share, and their JSON form
    (``model_type`` is set by :func:`~piezolab.models.base.register_model` on each subclass)."""

    levels: tuple[float, ...]
    width: float
    weights: tuple[float, ...]
    linear: float
    fitted_on: dict[str, Any] | None = field(default=None, compare=False)

    def __post_init__(self) -> None:
        _check_kp(type(self).__name__, self.levels, self.width, self.weights, self.linear)

    def to_json(self) -> dict[str, Any]:
        params = {"levels": list(self.levels), "width": float(self.width), "weights": list(self.weights),
                  "linear": float(self.linear)}
        return envelope(self.model_type, params, self.fitted_on)

    @classmethod
    def _from_params(cls, params: dict[str, Any], fitted_on: dict[str, Any] | None):
        return cls(tuple(params["levels"]), params["width"], tuple(params["weights"]), params["linear"], fitted_on)


@register_model("preisach_h")
@dataclass(frozen=True)
class PreisachHysteresis(_PreisachGrid):
    """A discretised Preisach operator: w2 = p0·w1 + Σ μ_ij s_ij[w1] (ramp hysterons on a grid).

    s_ij are the states of :func:`piezolab.hysteresis.kp_hysterons` on ``levels`` with ramp
    ``width`` (one hysteron per pair j ≤ i of grid levels: the Preisach plane α ≥ β cut into
    cells, each relay's switch spread over one cell so the output is continuous). The
    weights μ ≥ 0 are the Preisach density integrated over the cells; p0 = ``linear`` > 0
    keeps the operator strictly increasing, so its inverse exists and is exact
    (:class:`PreisachInverse`). It assumes no form of the stage's hysteresis beyond the
    Preisach properties (rate independence, wiping out, congruent minor loops).
    """

    @property
    def n_hysterons(self) -> int:
        return len(self.weights)

    def simulate(self, w1) -> np.ndarray:
        return kp_operator(_path(w1, "w1"), *_kp_arrays(self))

    def inverse(self) -> "PreisachInverse":
        return PreisachInverse(self.levels, self.width, self.weights, self.linear,
                               {"inverse_of": self.to_json()["params"]})

    # refinement hooks: μ = q² ≥ 0 and p0 = q0² > 0 without bounds; L̂1's gain is held
    # (no rescaled_input: a grid rescaled with the input would move off the data's range)
    def _refine_vector(self) -> np.ndarray:
        return np.sqrt(np.maximum(np.r_[self.linear, self.weights], 0.0))

    def _with_refine_vector(self, v) -> "PreisachHysteresis":
        q = np.asarray(v, dtype=np.float64)
        return PreisachHysteresis(self.levels, self.width, _floats(q[1:] * q[1:]),
                                  float(max(q[0] * q[0], 1e-12)), self.fitted_on)

    def _refine_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        k = 1 + len(self.weights)
        return np.full(k, -np.inf), np.full(k, np.inf)

    def _simulate_jacobian(self, w1, then=None):
        """(w2, ∂w2/∂q), q = :meth:`_refine_vector` (w2 is linear in q²); with ``then`` = (b, a)
        the Jacobian is returned through that filter (the sandwich's L̂2)."""
        x = _path(w1, "w1")
        levels, width, weights, linear = _kp_arrays(self)
        states = kp_hysterons(x, levels, width)
        q = self._refine_vector()
        jac = np.column_stack([x, states]) * (2.0 * q)
        if then is not None:
            jac = lfilter(then[0], then[1], jac, axis=0)
        return linear * x + states @ weights, jac


@register_model("preisach_h_inverse")
@dataclass(frozen=True)
class PreisachInverse(_PreisachGrid):
    """Inverse of :class:`PreisachHysteresis`: w1 = H⁻¹[w2] from rest, solved per sample
    (:func:`piezolab.hysteresis.kp_inverse`: the output is increasing and piecewise linear
    in the input from any state, so each sample's root is unique; exact to 1e-12)."""

    def __post_init__(self) -> None:
        super().__post_init__()
        if not self.linear > 0.0 or min(self.weights, default=0.0) < 0.0:
            raise ValueError("PreisachInverse: the operator must be increasing (linear > 0, weights >= 0)")

    def simulate(self, w2) -> np.ndarray:
        return kp_inverse(_path(w2, "w2"), *_kp_arrays(self))
