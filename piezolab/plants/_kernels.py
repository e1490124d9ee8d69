"""numba kernels of the reference plants (PLANT.md): one call processes a whole block.

Everything a kernel calls lives in this module: numba's on-disk cache only notices
edits to the file that holds the cached function, so helpers kept elsewhere could
leave a stale kernel behind.

Kernel signature (both plants)::

    kernel(u, params, state, noise, pos, out, sat_call, sat_total) -> bad

``u`` (n, n_axes) commands; ``params`` (n_axes, P) per-axis constants; ``state``
(n_axes, S) the state at the current instant, updated in place; ``noise`` (n_axes, L)
standard normal draws, instant k+1 of the block takes column pos+k (the columns before
pos are spent: the last of them gave the current measurement); ``out`` (n_signals·n_axes, n) the record,
signal-major; ``sat_call`` is overwritten with this block's saturated samples and added to
``sat_total``. Returns −1, or, without touching anything, ``k·n_axes + j`` for the first
non-finite command u[k, j].
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

# Converters (PLANT.md; same values as piezolab.plants.base).
_U_LOW, _U_HIGH = 0.0, 10.0
_DAC_LSB = 20.0 / 65536.0
_DAC_MIN, _DAC_MAX = -32768.0, 32767.0
_ADC_LSB = 60.0 / 65536.0
_ADC_MIN, _ADC_MAX = 0.0, 65535.0


@njit(cache=True, inline="always")
def _first_nonfinite(u):
    n, n_axes = u.shape
    for k in range(n):
        for j in range(n_axes):
            if not math.isfinite(u[k, j]):
                return k * n_axes + j
    return -1


@njit(cache=True, inline="always")
def _dac(u):
    """Clamp to the rated 0–10 V, then 16-bit DAC: (applied volts, saturated?)."""
    saturated = u < _U_LOW or u > _U_HIGH
    if u < _U_LOW:
        u = _U_LOW
    elif u > _U_HIGH:
        u = _U_HIGH
    code = math.floor(u / _DAC_LSB + 0.5)
    if code > _DAC_MAX:
        code = _DAC_MAX
    elif code < _DAC_MIN:
        code = _DAC_MIN
    return code * _DAC_LSB, saturated


@njit(cache=True, inline="always")
def _adc(y):
    """16-bit ADC over 0–60 µm: reported value (µm)."""
    code = math.floor(y / _ADC_LSB + 0.5)
    if code > _ADC_MAX:
        code = _ADC_MAX
    elif code < _ADC_MIN:
        code = _ADC_MIN
    return code * _ADC_LSB


@njit(cache=True)
def sense_at_rest(draw, noise_std):
    """Measured value at rest (y = 0) for one standard normal draw."""
    return _adc(0.0 + noise_std * draw)


# --------------------------------------------------------------------------- xt-stage


@njit(cache=True)
def _phi(c, lam):
    """(1 − e^(−cλ))/c, λ when c = 0: the closed form's path factor, accurate for small cλ."""
    if c == 0.0:
        return lam
    return -math.expm1(-c * lam) / c


@njit(cache=True)
def bouc_wen_step(h, dw1, alpha_d, beta, gamma):
    """Exact rate-independent Bouc–Wen update of h along a monotone increment dw1.

    dh = α d dw1 − β |dw1| h − γ dw1 |h|. Over path length λ in direction s:
    dh/dλ = s α d − c h with c = β + γ while s·h ≥ 0 and c = β − γ while s·h < 0,
    solved as h(λ) = h0 + (a − c h0)(1 − e^(−cλ))/c (a = s α d); a step in which h
    reaches 0 is split there.
    """
    if dw1 == 0.0:
        return h
    s = 1.0 if dw1 > 0.0 else -1.0
    lam = abs(dw1)
    a = s * alpha_d
    if s * h < 0.0:
        c = beta - gamma
        den = a - c * h
        if den * s > 0.0:
            # h reaches 0 after φ(c, λ*) = −h/den.
            phi_star = -h / den
            if c == 0.0:
                lam_star = phi_star
            else:
                lam_star = -math.log1p(-c * phi_star) / c
            if lam > lam_star:
                return a * _phi(beta + gamma, lam - lam_star)
        return h + den * _phi(c, lam)
    c = beta + gamma
    return h + (a - c * h) * _phi(c, lam)


@njit(cache=True)
def bouc_wen_path(w1, h0, alpha_d, beta, gamma):
    """h along the sampled path w1 (h[0] = h0 at w1[0]), each increment exact."""
    h = np.empty(w1.shape[0])
    if w1.shape[0] == 0:
        return h
    h[0] = h0
    for i in range(1, w1.shape[0]):
        h[i] = bouc_wen_step(h[i - 1], w1[i] - w1[i - 1], alpha_d, beta, gamma)
    return h


# params columns of xt-stage
XT_A1, XT_A2, XT_B1 = 0, 1, 2  # L1: w1(k) = a1 w1(k−1) + a2 w1(k−2) + b1 u(k−1)
XT_D, XT_ALPHA, XT_BETA, XT_GAMMA = 3, 4, 5, 6  # H
XT_C1, XT_C2, XT_E1, XT_E2 = 7, 8, 9, 10  # L2: y(k) = c1 y(k−1) + c2 y(k−2) + e1 w2(k−1) + e2 w2(k−2)
XT_COUPLING, XT_NOISE = 11, 12  # sensor: y_j + coupling·Σ_{i≠j} y_i + noise·z
XT_N_PARAMS = 13
# state columns of xt-stage (values at the current instant k)
XT_W1, XT_W1_PREV, XT_H, XT_W2, XT_W2_PREV, XT_Y, XT_Y_PREV, XT_MEAS = 0, 1, 2, 3, 4, 5, 6, 7
XT_N_STATE = 8
XT_N_SIGNALS = 7  # command, applied, measured, position, w1, w2, h


@njit(cache=True, inline="always")
def xt_run(u, params, state, noise, pos, out, sat_call, sat_total):
    bad = _first_nonfinite(u)
    if bad >= 0:
        return bad
    n, na = u.shape
    for j in range(na):
        sat_call[j] = 0
    for k in range(n):
        for j in range(na):
            p = params[j]
            st = state[j]
            command = u[k, j]
            applied, saturated = _dac(command)
            if saturated:
                sat_call[j] += 1
            w1, w1p, h, w2, w2p, y, yp = st[0], st[1], st[2], st[3], st[4], st[5], st[6]
            out[j, k] = command
            out[na + j, k] = applied
            out[2 * na + j, k] = st[XT_MEAS]
            out[3 * na + j, k] = y
            out[4 * na + j, k] = w1
            out[5 * na + j, k] = w2
            out[6 * na + j, k] = h
            w1n = p[XT_A1] * w1 + p[XT_A2] * w1p + p[XT_B1] * applied
            d = p[XT_D]
            hn = bouc_wen_step(h, w1n - w1, p[XT_ALPHA] * d, p[XT_BETA], p[XT_GAMMA])
            w2n = d * w1n - hn
            yn = p[XT_C1] * y + p[XT_C2] * yp + p[XT_E1] * w2 + p[XT_E2] * w2p
            st[XT_W1_PREV] = w1
            st[XT_W1] = w1n
            st[XT_H] = hn
            st[XT_W2_PREV] = w2
            st[XT_W2] = w2n
            st[XT_Y_PREV] = y
            st[XT_Y] = yn
        for j in range(na):
            others = 0.0
            for i in range(na):
                if i != j:
                    others += state[i, XT_Y]
            sensed = state[j, XT_Y] + params[j, XT_COUPLING] * others
            state[j, XT_MEAS] = _adc(sensed + params[j, XT_NOISE] * noise[j, pos + k])
    for j in range(na):
        sat_total[j] += sat_call[j]
    return -1


# ------------------------------------------------------------------------ cc-actuator

# params columns of cc-actuator (SI)
CC_M, CC_C, CC_K, CC_T = 0, 1, 2, 3
CC_SIGMA0, CC_SIGMA1, CC_SIGMA2, CC_FC, CC_FS, CC_VS = 4, 5, 6, 7, 8, 9
CC_SUBSTEPS, CC_FRICTION, CC_NOISE, CC_TS = 10, 11, 12, 13
CC_N_PARAMS = 14
# state columns: x (m), v (m/s), h (m), measured (µm)
CC_X, CC_V, CC_H, CC_MEAS = 0, 1, 2, 3
CC_N_STATE = 4
CC_N_SIGNALS = 7  # command, applied, measured, position, velocity_um_s, bristle_h, friction_n


@njit(cache=True)
def lugre_friction(v, h, p):
    """LuGre (ḣ, F_h): ḣ = v − |v| h / g(v), σ0 g(v) = Fc + (Fs − Fc) e^(−(v/vs)²)."""
    if p[CC_FRICTION] == 0.0:
        return 0.0, 0.0
    ratio = v / p[CC_VS]
    sigma0_g = p[CC_FC] + (p[CC_FS] - p[CC_FC]) * math.exp(-ratio * ratio)
    hdot = v - abs(v) * h * p[CC_SIGMA0] / sigma0_g
    return hdot, p[CC_SIGMA0] * h + p[CC_SIGMA1] * hdot + p[CC_SIGMA2] * v


@njit(cache=True)
def _cc_derivative(x, v, h, force_in, p):
    hdot, friction = lugre_friction(v, h, p)
    acc = (force_in - p[CC_C] * v - p[CC_K] * x - friction) / p[CC_M]
    return v, acc, hdot


@njit(cache=True)
def cc_run(u, params, state, noise, pos, out, sat_call, sat_total):
    bad = _first_nonfinite(u)
    if bad >= 0:
        return bad
    n, na = u.shape
    p = params[0]
    st = state[0]
    substeps = int(p[CC_SUBSTEPS])
    dt = p[CC_TS] / substeps
    half = 0.5 * dt
    sixth = dt / 6.0
    sat_call[0] = 0
    for k in range(n):
        command = u[k, 0]
        applied, saturated = _dac(command)
        if saturated:
            sat_call[0] += 1
        x, v, h = st[CC_X], st[CC_V], st[CC_H]
        out[0, k] = command
        out[1, k] = applied
        out[2, k] = st[CC_MEAS]
        out[3, k] = x * 1e6
        out[4, k] = v * 1e6
        out[5, k] = h * 1e6
        out[6, k] = lugre_friction(v, h, p)[1]
        force_in = p[CC_T] * applied  # zero-order hold over the sample
        for _ in range(substeps):
            k1x, k1v, k1h = _cc_derivative(x, v, h, force_in, p)
            k2x, k2v, k2h = _cc_derivative(x + half * k1x, v + half * k1v, h + half * k1h, force_in, p)
            k3x, k3v, k3h = _cc_derivative(x + half * k2x, v + half * k2v, h + half * k2h, force_in, p)
            k4x, k4v, k4h = _cc_derivative(x + dt * k3x, v + dt * k3v, h + dt * k3h, force_in, p)
            x += sixth * (k1x + 2.0 * k2x + 2.0 * k3x + k4x)
            v += sixth * (k1v + 2.0 * k2v + 2.0 * k3v + k4v)
            h += sixth * (k1h + 2.0 * k2h + 2.0 * k3h + k4h)
        st[CC_X], st[CC_V], st[CC_H] = x, v, h
        st[CC_MEAS] = _adc(x * 1e6 + p[CC_NOISE] * noise[0, pos + k])
    sat_total[0] += sat_call[0]
    return -1
