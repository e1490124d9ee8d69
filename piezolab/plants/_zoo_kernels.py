"""numba kernel of the plant zoo (:mod:`piezolab.plants.zoo`): one code path for every member.

Per axis, at 30 kHz::

    u → DAC → delay (0–3 samples) → driver D (discrete state space, order 1–3) → v
      → hysteresis H (one family, chosen by an integer code) → s → output polynomial → h
      → creep: q = h + Σ c_i,  c_i(k+1) = a_i c_i(k) + b_i h(k)   (first-order relaxations)
      → flexure F (discrete 2nd order) → y (position, µm)
      → sensor: y_true = gain·y + offset;  y_m = ADC(y_true + σ z)

u(k) reaches v at k+1+delay, h at the same instant, y one sample later: every member
has at least two samples of delay, so no output at instant k depends on u(k) (the
timing :class:`~piezolab.plants.base.Plant` requires).

Everything the kernel calls lives in this module (numba's on-disk cache only notices
edits to the file that holds the cached function). The DAC rule is therefore written
again here rather than imported from :mod:`piezolab.plants._kernels`; a test checks that
both agree bit for bit.

Hysteresis families (``H_*`` codes), each written from its physics and updated exactly
along the straight segment from v(k) to v(k+1), so that every rate-independent family
gives the same output whether a path is sampled once or twice as densely:

- ``H_PLAY``: Prandtl–Ishlinskii, s = w0 v + Σ w_i z_i with play operators
  z_i ← max(v − r⁺_i, min(v + r⁻_i, z_i)); r⁺ = r⁻ is the symmetric PI, r⁺ ≠ r⁻ the
  asymmetric one (ascending branches lag by r⁺, descending ones by r⁻).
- ``H_RATE_PLAY``: the same plays with thresholds r·(1 + κ tanh(|v̇|/ρ)): the loop widens
  with the input rate v̇ = Δv·fs (rate-dependent on purpose).
- ``H_RELAY``: Preisach, s = w0 v + Σ μ_i γ_i with relays γ_i ∈ {0, 1} that switch on at
  v ≥ α_i and off at v ≤ β_i (β_i < α_i), μ_i a density sampled on a grid.
- ``H_SMOOTH_HYSTERON``: Krasnosel'skii–Pokrovskii-type smooth hysterons
  k_i ← max(k_i, R((v − α_i)/w)) on ascent, min(k_i, R((v − β_i)/w)) on descent, R a C¹
  ridge from −1 to 1 over ±w; s = w0 v + Σ μ_i (k_i − k_i,rest).
- ``H_DUHEM``: Duhem / Coleman–Hodgdon, ds/dt = α_± |v̇| (f(v) − s) + v̇ g(v) with a
  cubic anhysteretic curve f, linear g and rates α₊ (ascent), α₋ (descent). Along a
  monotone segment this is a linear ODE in v with polynomial forcing, solved in closed
  form (:func:`_duhem_segment`).
- ``H_BOUC_WEN``: Bouc–Wen, dη = A dv − β_± |dv| η − γ_± dv |η|, s = D v − η, with
  β, γ depending on the direction (asymmetry); closed form per segment, split where η
  crosses 0 (:func:`_bouc_wen_segment`).

Kernel signature (the reference plants' one)::

    zoo_run(u, params, state, noise, pos, out, sat_call, sat_total) -> bad
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

# DAC of PLANT.md (both reference plants and every zoo member).
_U_LOW, _U_HIGH = 0.0, 10.0
_DAC_LSB = 20.0 / 65536.0
_DAC_MIN, _DAC_MAX = -32768.0, 32767.0
_ADC_MIN, _ADC_MAX = 0.0, 65535.0

# hysteresis family codes
H_PLAY, H_RATE_PLAY, H_RELAY, H_SMOOTH_HYSTERON, H_DUHEM, H_BOUC_WEN = 1, 2, 3, 4, 5, 6

MAX_HYSTERONS = 528  # operators per axis: up to a 33-level Preisach grid (528 relays)
MAX_CREEP = 3

# ---- params columns (per axis) ----
P_KIND, P_N, P_LINEAR = 0, 1, 2  # family code, number of operators, w0 (weight of v itself)
P_POLY1, P_POLY2, P_POLY3 = 3, 4, 5  # h = c1 s + c2 s² + c3 s³
# family scalars (meaning depends on P_KIND)
P_KAPPA, P_RHO = 6, 7  # H_RATE_PLAY: threshold growth κ, rate scale ρ (V/s)
P_WIDTH = 6  # H_SMOOTH_HYSTERON: ridge width w (V)
P_ALPHA_UP, P_ALPHA_DN, P_F1, P_F2, P_F3, P_G0, P_G1 = 6, 7, 8, 9, 10, 11, 12  # H_DUHEM
P_BW_A, P_BW_BETA_UP, P_BW_GAMMA_UP, P_BW_BETA_DN, P_BW_GAMMA_DN, P_BW_D = 6, 7, 8, 9, 10, 11  # H_BOUC_WEN
P_DRV_A = 16  # 3×3 row-major, padded with zeros below the driver's order
P_DRV_B = 25  # 3
P_DRV_C = 28  # 3
P_DELAY = 31  # samples of pure delay before the driver, 0–3
P_FLX_A = 32  # 2×2 row-major
P_FLX_B = 36  # 2
P_FLX_C = 38  # 2
P_N_CREEP = 40
P_CREEP_A = 41  # a_i = e^(−Ts/τ_i)
P_CREEP_B = 44  # b_i = g_i (1 − a_i)
P_GAIN, P_OFFSET, P_NOISE = 47, 48, 49  # sensor gain, offset (µm), noise σ (µm)
P_ADC_LOW, P_ADC_LSB = 50, 51  # ADC range start (µm) and LSB (µm)
P_FS = 52
P_OP = 64  # operator arrays: r⁺ / α at P_OP, r⁻ / β at P_OP + MAX, weight at P_OP + 2 MAX,
#            rest value (smooth hysterons) or relay order by β (Preisach) at P_OP + 3 MAX,
#            β sorted (Preisach) at P_OP + 4 MAX
N_PARAMS = P_OP + 5 * MAX_HYSTERONS

# ---- state columns (per axis, values at the current instant k) ----
S_MEAS, S_V, S_H, S_Q, S_Y, S_TRUE, S_CREEP = 0, 1, 2, 3, 4, 5, 6
S_XD = 8  # driver state, 3
S_FIFO = 11  # delayed commands, 3 (S_FIFO + i holds u(k−1−i))
S_XF = 14  # flexure state, 2
S_C = 16  # creep terms, 3
S_SCALAR = 19  # Duhem s / Bouc–Wen η / Preisach Σ μ γ
S_OP = 20  # operator memories (play z, relay γ, hysteron k)
N_STATE = S_OP + MAX_HYSTERONS
# record signals: command, applied, measured, position, drive (v), hysteresis (h), creep, sensor_true
N_SIGNALS = 8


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
    """Clamp to the rated 0–10 V, then the 16-bit DAC over ±10 V: (applied volts, saturated?)."""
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
def _adc(y, low, lsb):
    """16-bit ADC over [low, low + 65536·lsb): the reported value (µm)."""
    code = math.floor((y - low) / lsb + 0.5)
    if code > _ADC_MAX:
        code = _ADC_MAX
    elif code < _ADC_MIN:
        code = _ADC_MIN
    return low + code * lsb


@njit(cache=True)
def _one_minus_exp(c, lam):
    """(1 − e^(−cλ))/c, λ when c = 0 (accurate for small cλ)."""
    if c == 0.0:
        return lam
    return -math.expm1(-c * lam) / c


@njit(cache=True)
def _bouc_wen_segment(eta, dv, a_gain, beta, gamma):
    """η after the straight segment dv of dη = A dv − β|dv|η − γ dv|η|.

    With path length λ = |dv| and direction σ = sign(dv): dη/dλ = σA − c η, c = β + γ
    while σ·η ≥ 0 and c = β − γ while σ·η < 0 (β > |γ|). Each piece relaxes
    exponentially towards σA/c: η(λ) = η0 + (σA − cη0)(1 − e^(−cλ))/c. If η starts of
    the opposite sign and reaches 0 within the segment, the rest of the segment runs
    from η = 0 with the other c.
    """
    if dv == 0.0:
        return eta
    sigma = 1.0 if dv > 0.0 else -1.0
    lam = abs(dv)
    a = sigma * a_gain
    if sigma * eta < 0.0:
        c = beta - gamma
        # η reaches 0 after λ* with e^(−cλ*) = a / (a − cη)
        lam_zero = math.log1p(-c * eta / a) / c if c != 0.0 else -eta / a
        if lam <= lam_zero:
            return eta + (a - c * eta) * _one_minus_exp(c, lam)
        return a * _one_minus_exp(beta + gamma, lam - lam_zero)
    c = beta + gamma
    return eta + (a - c * eta) * _one_minus_exp(c, lam)


@njit(cache=True, inline="always")
def _cubic(c0, c1, c2, c3, x):
    return c0 + x * (c1 + x * (c2 + x * c3))


@njit(cache=True)
def _duhem_particular(c0, c1, c2, c3, x, alpha, ascending):
    """A polynomial solution P of P' + αP = q (ascending) or P' − αP = q (descending) at x.

    q(x) = c0 + c1 x + c2 x² + c3 x³. Ascending: P = Σ_j (−1)^j q^(j)/α^(j+1);
    descending: P = −Σ_j q^(j)/α^(j+1) (both finite: q is a cubic).
    """
    q0 = _cubic(c0, c1, c2, c3, x)
    q1 = c1 + x * (2.0 * c2 + 3.0 * c3 * x)
    q2 = 2.0 * c2 + 6.0 * c3 * x
    q3 = 6.0 * c3
    inv = 1.0 / alpha
    if ascending:
        return inv * (q0 - inv * (q1 - inv * (q2 - inv * q3)))
    return -inv * (q0 + inv * (q1 + inv * (q2 + inv * q3)))


@njit(cache=True)
def _duhem_segment(s, v0, v1, p):
    """s after the straight segment v0 → v1 of ds/dt = α|v̇|(f(v) − s) + v̇ g(v).

    Ascending (v̇ > 0): ds/dv = α₊(f − s) + g, i.e. s' + α₊ s = α₊ f + g;
    descending: ds/dv = −α₋(f − s) + g, i.e. s' − α₋ s = −α₋ f + g. With a polynomial
    particular solution P the segment is s(v1) = P(v1) + (s(v0) − P(v0)) e^(∓α (v1 − v0)).
    f(v) = f1 v + f2 v² + f3 v³, g(v) = g0 + g1 v.
    """
    dv = v1 - v0
    if dv == 0.0:
        return s
    f1, f2, f3, g0, g1 = p[P_F1], p[P_F2], p[P_F3], p[P_G0], p[P_G1]
    if dv > 0.0:
        alpha = p[P_ALPHA_UP]
        c0, c1, c2, c3 = g0, alpha * f1 + g1, alpha * f2, alpha * f3
        p0 = _duhem_particular(c0, c1, c2, c3, v0, alpha, True)
        p1 = _duhem_particular(c0, c1, c2, c3, v1, alpha, True)
        return p1 + (s - p0) * math.exp(-alpha * dv)
    alpha = p[P_ALPHA_DN]
    c0, c1, c2, c3 = g0, -alpha * f1 + g1, -alpha * f2, -alpha * f3
    p0 = _duhem_particular(c0, c1, c2, c3, v0, alpha, False)
    p1 = _duhem_particular(c0, c1, c2, c3, v1, alpha, False)
    return p1 + (s - p0) * math.exp(alpha * dv)


@njit(cache=True, inline="always")
def _ridge(x):
    """The smooth hysterons' ridge: −1, x(3 − x²)/2 on −1…1 (C¹, increasing), +1."""
    if x <= -1.0:
        return -1.0
    if x >= 1.0:
        return 1.0
    return 0.5 * x * (3.0 - x * x)


@njit(cache=True)
def hysteresis_step(p, st, v0, v1):
    """Move the hysteresis memory in ``st`` along v0 → v1; returns h(v1) (before creep)."""
    kind = int(p[P_KIND])
    n = int(p[P_N])
    m = MAX_HYSTERONS
    s = p[P_LINEAR] * v1
    if kind == H_PLAY or kind == H_RATE_PLAY:
        scale = 1.0
        if kind == H_RATE_PLAY:
            scale = 1.0 + p[P_KAPPA] * math.tanh(abs(v1 - v0) * p[P_FS] / p[P_RHO])
        for i in range(n):
            z = st[S_OP + i]
            low = v1 - scale * p[P_OP + i]
            high = v1 + scale * p[P_OP + m + i]
            if z < low:
                z = low
            elif z > high:
                z = high
            st[S_OP + i] = z
            s += p[P_OP + 2 * m + i] * z
    elif kind == H_RELAY:
        # Relays sorted by α (β alongside), their order by β at P_OP + 3 MAX and the sorted
        # β at P_OP + 4 MAX. After every step all relays with α ≤ v are on and all with
        # β ≥ v off, so a step switches on exactly those with α in (v0, v1] (ascent) or
        # off those with β in [v1, v0) (descent): the same states as testing every relay
        # at v1. μ are multiples of 2⁻⁴⁰, so the running sum is exact in any order.
        total = st[S_SCALAR]
        if v1 > v0:
            alphas = p[P_OP : P_OP + n]
            start = np.searchsorted(alphas, v0, side="right")
            stop = np.searchsorted(alphas, v1, side="right")
            for i in range(start, stop):
                if st[S_OP + i] == 0.0:
                    st[S_OP + i] = 1.0
                    total += p[P_OP + 2 * m + i]
        elif v1 < v0:
            betas = p[P_OP + 4 * m : P_OP + 4 * m + n]
            start = np.searchsorted(betas, v1, side="left")
            stop = np.searchsorted(betas, v0, side="left")
            for r in range(start, stop):
                i = int(p[P_OP + 3 * m + r])
                if st[S_OP + i] == 1.0:
                    st[S_OP + i] = 0.0
                    total -= p[P_OP + 2 * m + i]
        st[S_SCALAR] = total
        s += total
    elif kind == H_SMOOTH_HYSTERON:
        # k ← max(k, R((v − α)/w)) on ascent, min(k, R((v − β)/w)) on descent; a
        # saturated hysteron (k = ±1) cannot move further that way and is skipped
        width = p[P_WIDTH]
        total = 0.0
        for i in range(n):
            k = st[S_OP + i]
            if v1 > v0 and k < 1.0:
                ridge = _ridge((v1 - p[P_OP + i]) / width)
                if ridge > k:
                    k = ridge
                    st[S_OP + i] = k
            elif v1 < v0 and k > -1.0:
                ridge = _ridge((v1 - p[P_OP + m + i]) / width)
                if ridge < k:
                    k = ridge
                    st[S_OP + i] = k
            total += p[P_OP + 2 * m + i] * (k - p[P_OP + 3 * m + i])
        s += total
    elif kind == H_DUHEM:
        st[S_SCALAR] = _duhem_segment(st[S_SCALAR], v0, v1, p)
        s += st[S_SCALAR]
    elif kind == H_BOUC_WEN:
        if v1 >= v0:
            beta, gamma = p[P_BW_BETA_UP], p[P_BW_GAMMA_UP]
        else:
            beta, gamma = p[P_BW_BETA_DN], p[P_BW_GAMMA_DN]
        eta = _bouc_wen_segment(st[S_SCALAR], v1 - v0, p[P_BW_A], beta, gamma)
        st[S_SCALAR] = eta
        s += p[P_BW_D] * v1 - eta
    return s * (p[P_POLY1] + s * (p[P_POLY2] + s * p[P_POLY3]))


@njit(cache=True)
def hysteresis_rest(p, st):
    """The hysteresis memory at rest (v = 0, reached from below)."""
    m = MAX_HYSTERONS
    for i in range(m):
        st[S_OP + i] = 0.0
    st[S_SCALAR] = 0.0
    if int(p[P_KIND]) == H_SMOOTH_HYSTERON:
        for i in range(int(p[P_N])):
            st[S_OP + i] = p[P_OP + 3 * m + i]


@njit(cache=True)
def hysteresis_path(v, p):
    """h along the sampled path ``v`` from rest (v[0] is reached from 0 in one segment)."""
    st = np.zeros(N_STATE)
    hysteresis_rest(p, st)
    h = np.empty(v.shape[0])
    previous = 0.0
    for i in range(v.shape[0]):
        h[i] = hysteresis_step(p, st, previous, v[i])
        previous = v[i]
    return h


@njit(cache=True)
def zoo_run(u, params, state, noise, pos, out, sat_call, sat_total):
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
            out[j, k] = command
            out[na + j, k] = applied
            out[2 * na + j, k] = st[S_MEAS]
            out[3 * na + j, k] = st[S_Y]
            out[4 * na + j, k] = st[S_V]
            out[5 * na + j, k] = st[S_H]
            out[6 * na + j, k] = st[S_CREEP]
            out[7 * na + j, k] = st[S_TRUE]
            # pure delay: the driver sees u(k − delay)
            delay = int(p[P_DELAY])
            if delay == 0:
                driven = applied
            else:
                driven = st[S_FIFO + delay - 1]
                for i in range(delay - 1, 0, -1):
                    st[S_FIFO + i] = st[S_FIFO + i - 1]
                st[S_FIFO] = applied
            # driver: x(k+1) = A x(k) + B u_d(k), v = C x
            x0, x1, x2 = st[S_XD], st[S_XD + 1], st[S_XD + 2]
            n0 = p[P_DRV_A] * x0 + p[P_DRV_A + 1] * x1 + p[P_DRV_A + 2] * x2 + p[P_DRV_B] * driven
            n1 = p[P_DRV_A + 3] * x0 + p[P_DRV_A + 4] * x1 + p[P_DRV_A + 5] * x2 + p[P_DRV_B + 1] * driven
            n2 = p[P_DRV_A + 6] * x0 + p[P_DRV_A + 7] * x1 + p[P_DRV_A + 8] * x2 + p[P_DRV_B + 2] * driven
            st[S_XD], st[S_XD + 1], st[S_XD + 2] = n0, n1, n2
            v_new = p[P_DRV_C] * n0 + p[P_DRV_C + 1] * n1 + p[P_DRV_C + 2] * n2
            # creep relaxes towards g_i h, driven by h(k)
            h_old = st[S_H]
            creep = 0.0
            for i in range(int(p[P_N_CREEP])):
                c = p[P_CREEP_A + i] * st[S_C + i] + p[P_CREEP_B + i] * h_old
                st[S_C + i] = c
                creep += c
            # flexure, driven by q(k) (zero-order hold)
            q_old = st[S_Q]
            f0, f1 = st[S_XF], st[S_XF + 1]
            g0 = p[P_FLX_A] * f0 + p[P_FLX_A + 1] * f1 + p[P_FLX_B] * q_old
            g1 = p[P_FLX_A + 2] * f0 + p[P_FLX_A + 3] * f1 + p[P_FLX_B + 1] * q_old
            st[S_XF], st[S_XF + 1] = g0, g1
            y = p[P_FLX_C] * g0 + p[P_FLX_C + 1] * g1
            # hysteresis along v(k) → v(k+1)
            h_new = hysteresis_step(p, st, st[S_V], v_new)
            st[S_V] = v_new
            st[S_H] = h_new
            st[S_CREEP] = creep
            st[S_Q] = h_new + creep
            st[S_Y] = y
            true = p[P_GAIN] * y + p[P_OFFSET]
            st[S_TRUE] = true
            st[S_MEAS] = _adc(true + p[P_NOISE] * noise[j, pos + k], p[P_ADC_LOW], p[P_ADC_LSB])
    for j in range(na):
        sat_total[j] += sat_call[j]
    return -1


@njit(cache=True)
def zoo_rest_measurement(p, draw):
    """Measured value at rest (y = 0, reading = offset) for one standard normal draw."""
    return _adc(p[P_OFFSET] + p[P_NOISE] * draw, p[P_ADC_LOW], p[P_ADC_LSB])
