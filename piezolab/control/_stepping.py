"""Per-sample forms of the identified blocks, for controllers that run them beside the plant.

The models of :mod:`piezolab.models` simulate whole paths (``simulate(u)``); an IMC or a
feedforward controller needs them one sample at a time. :func:`block_for` turns a model
into a *block*: ``reset()``, ``step(x) -> float`` (the output at the instant whose input
is x) and its state in one or a few small float64 arrays updated in place by the numba
kernels below, so a step allocates nothing and a later compiled loop can call the
kernels directly. A block stepped along a path gives ``model.simulate(path)``: bit for
bit for :class:`LTIBlock` (the same transposed direct form II as ``scipy.signal.lfilter``)
and the Bouc–Wen blocks, to rounding (≲1e−12) for the others (sums in another order).

:func:`solve_input` re-takes a step so that it gives a wanted output (the IMC's
anti-windup at clamped samples).

All kernels live in this module: numba's on-disk cache only notices edits to the file
that holds the cached function (see :mod:`piezolab.plants._kernels`; the models' Bouc–Wen
increment lives in :mod:`piezolab.hysteresis`).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from piezolab.hysteresis import pi_inverse_parameters
from piezolab.hysteresis import poly_inverse_one as _poly_inverse_one
from piezolab.hysteresis import poly_out as _poly_out
from piezolab.hysteresis import poly_slope as _poly_slope
from piezolab.models.hysteresis_models import (BoucWenHysteresis, BoucWenInverse, ExpandedInputNNHysteresis,
                                               GeneralizedPIHysteresis, GeneralizedPIInverse,
                                               bouc_wen_inverse_increment)
from piezolab.models.lti import LTIModel
from piezolab.hysteresis import bouc_wen_increment as bouc_wen_step

__all__ = ["LTIBlock", "block_for", "solve_input"]


# --------------------------------------------------------------------------- kernels


@njit(cache=True, inline="always")
def _lti_step(b, a, z, x):
    """y(k) of lfilter(b, a) for input x(k); z (len(b) − 1 ≥ 1) updated in place."""
    y = z[0] + b[0] * x
    last = b.shape[0] - 1
    for i in range(last - 1):
        z[i] = z[i + 1] + x * b[i + 1] - y * a[i + 1]
    z[last - 1] = x * b[last] - y * a[last]
    return y


@njit(cache=True, inline="always")
def _bouc_wen_forward_step(p, s, w1):
    """p = [d, α·d, β, γ]; s = [w1(k−1), h]; returns w2 = d·w1 − h."""
    h = bouc_wen_step(s[1], w1 - s[0], p[1], p[2], p[3])
    s[0], s[1] = w1, h
    return p[0] * w1 - h


@njit(cache=True, inline="always")
def _bouc_wen_inverse_step(p, s, w2):
    """One sample of :class:`BoucWenInverse`; p = [d, α·d, β, γ], s = [w1, h, v = d·w1 − h]."""
    d, alpha_d, beta, gamma = p[0], p[1], p[2], p[3]
    x, h, v = s[0], s[1], s[2]
    target = w2 - v
    if target == 0.0:
        return x
    step, h = bouc_wen_inverse_increment(x, h, target, d, alpha_d, beta, gamma)
    x += step
    s[0], s[1], s[2] = x, h, d * x - h
    return x


@njit(cache=True)
def _play_sum(r, w, y, x):
    """Σ wⱼ playⱼ(x) with the play outputs y updated in place."""
    total = 0.0
    for j in range(r.shape[0]):
        y[j] = max(x - r[j], min(x + r[j], y[j]))
        total += w[j] * y[j]
    return total


@njit(cache=True)
def _gpi_forward_step(r, w, linear, coefs, scale, y, w1):
    return _poly_out(linear * w1 + _play_sum(r, w, y, w1), coefs, scale)


@njit(cache=True)
def _gpi_inverse_step(coefs, scale, r_inv, w_inv, p_inv, y, w2):
    """One sample of :class:`GeneralizedPIInverse`: v = g⁻¹(w2) on g's increasing branch
    (:func:`piezolab.hysteresis.poly_inverse_one`: saturated at the branch's end, where an
    IMC's target can ask for more than g gives), then the PI inverse."""
    v = _poly_inverse_one(w2, coefs, scale)
    return p_inv * v + _play_sum(r_inv, w_inv, y, v)


@njit(cache=True)
def _nn_step(x, backlash, r, op_w, op_y, prev, xh, ph, x_mean, x_scale, w_hidden, b_hidden, w_out, c, oh, bias):
    """One sample of :class:`ExpandedInputNNHysteresis` in free run (state: op_y, prev, xh, ph, oh).

    ``w_hidden`` is the (n_hidden, 2(m+1)) weight matrix flattened row by row, so the
    block's arrays can also live in one flat buffer (:mod:`piezolab.control._compiled`).
    """
    psi = 0.0
    if backlash:
        step = x - prev[0]
        for j in range(r.shape[0]):
            if step > 0.0:
                op_y[j] = x + r[j]
            elif step < 0.0:
                op_y[j] = x - r[j]
            psi += op_w[j] * op_y[j]
        prev[0] = x
    else:
        psi = _play_sum(r, op_w, op_y, x)
    m1 = xh.shape[0]
    for i in range(m1 - 1, 0, -1):
        xh[i] = xh[i - 1]
        ph[i] = ph[i - 1]
    xh[0], ph[0] = x, psi
    f = bias
    row = 2 * m1
    for h in range(b_hidden.shape[0]):
        act = b_hidden[h]
        for i in range(m1):
            act += w_hidden[h * row + i] * ((xh[i] - x_mean[i]) / x_scale[i])
            act += w_hidden[h * row + m1 + i] * ((ph[i] - x_mean[m1 + i]) / x_scale[m1 + i])
        f += w_out[h] * math.tanh(act)
    o = f
    n = oh.shape[0]
    for i in range(n):
        o += c[i] * oh[i]
    for i in range(n - 1, 0, -1):
        oh[i] = oh[i - 1]
    if n:
        oh[0] = o
    return o


# --------------------------------------------------------------------------- blocks


class _Block:
    """State arrays (``_states``) with a saved copy, for :func:`solve_input`'s trial steps."""

    __slots__ = ("_states", "_saved")

    def _init_states(self, *states: np.ndarray) -> None:
        self._states = states
        self._saved = tuple(np.zeros_like(x) for x in states)

    def reset(self) -> None:
        for x in self._states:
            x[:] = 0.0

    def save(self) -> None:
        """Remember the state (before a step that may have to be taken again)."""
        for x, keep in zip(self._states, self._saved):
            keep[:] = x

    def restore(self) -> None:
        """Back to the state of the last :meth:`save`."""
        for x, keep in zip(self._states, self._saved):
            x[:] = keep


class LTIBlock(_Block):
    """y(k) = Σ bⱼ x(k−j) − Σ aᵢ y(k−i), a[0] = 1; ``lfilter``'s recursion, bit for bit."""

    __slots__ = ("b", "a", "z")

    def __init__(self, b, a=(1.0,)) -> None:
        b = np.atleast_1d(np.asarray(b, dtype=np.float64))
        a = np.atleast_1d(np.asarray(a, dtype=np.float64))
        if a[0] != 1.0:
            raise ValueError(f"a: the first denominator coefficient must be 1, got {a[0]!r}")
        size = max(len(a), len(b), 2)
        self.b = np.zeros(size)
        self.a = np.zeros(size)
        self.b[: len(b)], self.a[: len(a)] = b, a
        self.z = np.zeros(size - 1)
        self._init_states(self.z)

    @property
    def static_gain(self) -> float:
        return float(self.b.sum() / self.a.sum())

    def set_steady(self, x: float) -> None:
        """The state of a block that has seen the constant input x forever (output G(1)·x)."""
        y = self.static_gain * x
        last = len(self.b) - 1
        self.z[last - 1] = x * self.b[last] - y * self.a[last]
        for i in range(last - 2, -1, -1):
            self.z[i] = self.z[i + 1] + x * self.b[i + 1] - y * self.a[i + 1]

    def input_for(self, y: float) -> float:
        """The input x for which the next :meth:`step` returns y (b[0] ≠ 0)."""
        return (y - self.z[0]) / self.b[0]

    def step(self, x: float) -> float:
        return _lti_step(self.b, self.a, self.z, x)


class _BoucWenBlock(_Block):
    __slots__ = ("p", "s", "_kernel")

    def __init__(self, model, kernel) -> None:
        self.p = np.array([model.d, model.alpha * model.d, model.beta, model.gamma], dtype=np.float64)
        self._kernel = kernel
        self.s = np.zeros(3)
        self._init_states(self.s)

    def step(self, x: float) -> float:
        return self._kernel(self.p, self.s, x)


class _GPIBlock(_Block):
    __slots__ = ("model", "r", "w", "coefs", "y", "inverse", "p_inv")

    def __init__(self, model, inverse: bool) -> None:
        self.model, self.inverse = model, inverse
        self.coefs = np.asarray(model.coefs, dtype=np.float64)
        if inverse:
            self.r, self.w, self.p_inv = pi_inverse_parameters(model.thresholds, model.weights, model.linear)
        else:
            self.r = np.asarray(model.thresholds, dtype=np.float64)
            self.w = np.asarray(model.weights, dtype=np.float64)
        self.y = np.zeros(len(self.r))
        self._init_states(self.y)

    def step(self, x: float) -> float:
        m = self.model
        if self.inverse:
            return _gpi_inverse_step(self.coefs, m.v_scale, self.r, self.w, self.p_inv, self.y, x)
        return _gpi_forward_step(self.r, self.w, m.linear, self.coefs, m.v_scale, self.y, x)


class _NNBlock(_Block):
    __slots__ = ("args", "backlash", "bias")

    def __init__(self, model: ExpandedInputNNHysteresis) -> None:
        f = lambda v: np.ascontiguousarray(v, dtype=np.float64)  # noqa: E731
        self.backlash = model.operator == "backlash_inverse"
        self.bias = float(model.bias)
        m1 = model.m + 1
        states = (np.zeros(len(model.thresholds)), np.zeros(1), np.zeros(m1), np.zeros(m1), np.zeros(model.n))
        self._init_states(*states)
        self.args = (f(model.thresholds), f(model.op_weights), states[0], states[1], states[2], states[3],
                     f(model.x_mean), f(model.x_scale), f(np.asarray(model.w_hidden).reshape(-1)),
                     f(model.b_hidden), f(model.w_out), f(model.c), states[4])

    def step(self, x: float) -> float:
        return _nn_step(x, self.backlash, *self.args, self.bias)


def solve_input(block, target: float, x0: float, y0: float, *, slope: float = 1.0, tol: float = 1e-13) -> float:
    """Step ``block`` from its saved state with the input x that gives ``target``; return x.

    ``x0`` is an input already tried from the saved state, with output ``y0``. The output
    is taken as increasing in x (a hysteresis block or its inverse): the bracket grows by
    doubling from x0 (first step (target − y0)/``slope``) until it holds the target, then
    the Illinois method closes it; the block is left stepped with the final x. Used at
    clamped samples only (each trial is a restore and a step).
    """

    def g(x: float) -> float:
        block.restore()
        return block.step(x) - target

    lo, f_lo = x0, y0 - target
    if f_lo == 0.0:
        g(x0)
        return x0
    step = -f_lo / slope
    hi = x0 + step
    f_hi = g(hi)
    for _ in range(60):
        if f_hi * f_lo <= 0.0:
            break
        lo, f_lo = hi, f_hi
        step *= 2.0
        hi = x0 + step
        f_hi = g(hi)
    else:
        g(hi)
        return hi
    side, mid = 0, hi
    for _ in range(200):
        if f_hi == 0.0:
            mid = hi
            break
        mid = (lo * f_hi - hi * f_lo) / (f_hi - f_lo)
        f_mid = g(mid)
        if f_mid == 0.0 or abs(hi - lo) <= tol * (1.0 + abs(mid)):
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
    g(mid)
    return mid


def block_for(model):
    """The per-sample block of an LTI or hysteresis model (see the module docstring)."""
    if isinstance(model, LTIModel):
        return LTIBlock(model.b, model.a)
    if isinstance(model, BoucWenHysteresis):
        return _BoucWenBlock(model, _bouc_wen_forward_step)
    if isinstance(model, BoucWenInverse):
        return _BoucWenBlock(model, _bouc_wen_inverse_step)
    if isinstance(model, GeneralizedPIHysteresis):
        return _GPIBlock(model, inverse=False)
    if isinstance(model, GeneralizedPIInverse):
        return _GPIBlock(model, inverse=True)
    if isinstance(model, ExpandedInputNNHysteresis):
        return _NNBlock(model)
    raise TypeError(f"block_for: no per-sample form for {type(model).__name__}")

