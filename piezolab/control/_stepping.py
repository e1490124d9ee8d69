"""Per-sample kernels of the identified blocks and of the controllers that run them: the one implementation.

The models of :mod:`piezolab.models` simulate whole paths (``simulate(u)``); an IMC or a
feedforward controller needs them one sample at a time. :func:`block_for` turns a model
into a *block*: ``reset()``, ``step(x) -> float`` (the output at the instant whose input
is x) and its state in one or a few small float64 arrays updated in place by the numba
kernels below, so a step allocates nothing. A block stepped along a path gives
``model.simulate(path)``: bit for bit for :class:`LTIBlock` (the same transposed direct
form II as ``scipy.signal.lfilter``), the Bouc–Wen blocks and the Preisach blocks (the same
:func:`~piezolab.hysteresis.kp_step` / :func:`~piezolab.hysteresis.kp_inverse_step` as
``simulate``), to rounding (≲1e−12) for the others (sums in another order).

**Controllers.** The PID, IMC and ff-PID keep their constants and state in the slot arrays
of a :class:`KernelState` (layout below) and their ``step`` is their kind's kernel
(:data:`STEP_KERNELS`: :func:`step_pid`, :func:`step_imc`, :func:`step_ff_pid`), the same
law the compiled loops of :mod:`piezolab.control._compiled` call for every loop axis
(:func:`controller_step`): one implementation of each law, wherever it runs. A controller
is ``N_FLOAT_SLOTS`` float64 arrays and ``N_INT_SLOTS`` int64 arrays, held in one flat
buffer of each with its slot offsets, ``F`` = (float buffer, offsets) and ``I`` = (int
buffer, offsets); a loop concatenates the controllers of all its axes, axis c's slot s
being number ``c * N_FLOAT_SLOTS + s`` (:func:`_s`), so one kernel serves any mix of
controller types on the axes. The slots an IMC uses:

- ``F_*``: the filter F (b, a, z); ``P1_*``, ``PH_*``, ``P2_*``: Ĝ_p = L̂2′ Ĥ L̂1′;
  ``C2_*``, ``CH_*``, ``C1_*``: G_c = L̂1⁻¹ Ĥ⁻¹ L̂2⁻¹ with saved copies of the states
  (``*_ZS``, ``CH_SS``) for the back-calculation at clamped samples;
- ``REF`` the stored reference, ``CFG`` constants, ``ST`` float state, ``I_CFG`` integer
  constants, ``I_ST`` integer state (``IST_*``).

A PID uses only ``CFG`` = [kp, ki, kd, bias, u_min, u_max], ``ST`` = [I, e_prev] and
``I_ST``; a feedforward-PID the G_c slots, ``REF``, ``CFG`` = [kp, ki, kd, u_min, u_max]
and ``ST`` = [I, e_prev, u_ff, s2, s1]; an IMC ``CFG`` = [u_min, u_max, F(1), λ], ``ST`` =
[y_p, d_m, s2, s1, D(k−1), D(k−2), the last target G_c took] (D: the governor's deficit).

**Hysteresis blocks** in a controller's slots are (kind, P, S, L): constants, state,
sizes, one flat array each (:func:`flat_hysteresis`; layouts: :func:`_hysteresis_step`).

:func:`_solve_input` (the one root finder) re-takes a step of a flat hysteresis block so
that it gives a wanted output: the IMC's and ff-PID's back-calculation at clamped samples.

**Compile time.** A cold compile is paid per function, and a function's cost includes
optimising every kernel it calls once more, so the controllers' kernels are shaped for it:
the Python steps have one entry kernel per kind (a PID compiles its law in ~1 s, not the
IMC's and ff-PID's chains); the big steps (:func:`controller_step`, :func:`_imc_step`,
:func:`_ff_pid_step`, the chains, :func:`_hysteresis_step`) are functions the loops call,
compiled once and shared by the Python steps and both loop kernels, rather than inlined
into each; no literal integer is passed to them (:func:`_int`); copies are loops
(:func:`_copy`). On a cold cache the three Python steps take ~23 s together (the IMC ~20 s:
Ĥ and Ĥ⁻¹ of every hysteresis family), the loops' kernels ~27 s more (33.6 s for each
process's first step, whatever the kind, when one kernel served all three). A family is a
branch of :func:`_hysteresis_step`, not an entry kernel: the discretised Preisach's brought
its three kernels from :mod:`piezolab.hysteresis` (``kp_step``, ``_kp_trial``,
``kp_inverse_step``: 1.2 s of cold compiling on their own) into the chains, and the
back-calculation of its inverse is one ``kp_step`` (:func:`_solve_input`), not a search.
:mod:`piezolab.control.warm` (``make setup``) fills the cache; the services load it before
they say ready.

All kernels live in this module: numba's on-disk cache only notices edits to the file
that holds the cached function (see :mod:`piezolab.plants._kernels`; the models' Bouc–Wen
increment and Preisach steps live in :mod:`piezolab.hysteresis`). The compiled loops call
them: after editing this file, touch :mod:`piezolab.control._compiled`; after editing
:mod:`piezolab.hysteresis` or :mod:`piezolab.models.hysteresis_models`, touch this file too.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from piezolab.hysteresis import kp_inverse_step, kp_step
from piezolab.hysteresis import poly_inverse_one as _poly_inverse_one
from piezolab.hysteresis import poly_out as _poly_out
from piezolab.hysteresis import poly_slope as _poly_slope
from piezolab.models.hysteresis_models import (BoucWenHysteresis, BoucWenInverse, ExpandedInputNNHysteresis,
                                               GeneralizedPIHysteresis, GeneralizedPIInverse, PreisachHysteresis,
                                               PreisachInverse, bouc_wen_inverse_increment)
from piezolab.models.lti import LTIModel
from piezolab.hysteresis import bouc_wen_increment as bouc_wen_step

__all__ = ["KernelState", "LTIBlock", "STEP_KERNELS", "block_for", "flat_hysteresis", "step_ff_pid", "step_imc",
           "step_pid"]

# controller kinds
PID, IMC, FF_PID = 1, 2, 3
# hysteresis block kinds (the codes are I_CFG entries of built controllers: new kinds take new numbers)
BW_FORWARD, BW_INVERSE, GPI_FORWARD, GPI_INVERSE, NN = 1, 2, 3, 4, 5
PREISACH_FORWARD, PREISACH_INVERSE = 6, 7
# Ĥ⁻¹ as the input that gives the wanted output of the forward block of kind k, found per
# sample (:func:`_solved_step`): kind SOLVED + k, the forward block's P, S, L in the slots.
SOLVED = 100
# float slots of one controller
(F_B, F_A, F_Z,
 P1_B, P1_A, P1_Z, PH_P, PH_S, P2_B, P2_A, P2_Z,
 C2_B, C2_A, C2_Z, C2_ZS, CH_P, CH_S, CH_SS, C1_B, C1_A, C1_Z, C1_ZS,
 REF, CFG, ST) = range(25)
N_FLOAT_SLOTS = 25
# int slots of one controller
I_CFG, I_ST, PH_L, CH_L = range(4)
N_INT_SLOTS = 4
# I_CFG entries (IMC, ff-PID)
ICFG_PREVIEW, ICFG_TWO_DOF, ICFG_H_KIND, ICFG_H_INV_KIND = 0, 1, 2, 3
# I_ST entries: IST_FLAG is the IMC's "first step" and the PIDs' "has a previous error";
# IST_FAULT: why the last step failed (FAULT_*), written when a step reports a fault
IST_FLAG, IST_TRACKING, IST_K, IST_SATURATED, IST_HAS_REF, IST_FAULT = 0, 1, 2, 3, 4, 5
N_INT_STATE = 6
# a controller's fault (the Controller protocol): a non-finite y or r (nothing changed), NaN from its arithmetic
FAULT_NONE, FAULT_INPUT, FAULT_NAN = 0, 1, 2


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
def _gpi_forward_step(r, w, linear, coefs, scale, shift, y, w1):
    """One sample of :class:`GeneralizedPIHysteresis`: ``shift`` = Σ wᵢ ρ rᵢ, the plays' sum at rest."""
    return _poly_out(linear * w1 + _play_sum(r, w, y, w1) - shift, coefs, scale)


@njit(cache=True)
def _gpi_inverse_step(coefs, scale, r_inv, w_inv, p_inv, shift, y, w2):
    """One sample of :class:`GeneralizedPIInverse`: v = g⁻¹(w2) on g's increasing branch
    (:func:`piezolab.hysteresis.poly_inverse_one`: saturated at the branch's end, where an
    IMC's target can ask for more than g gives), then the PI inverse of v + ``shift``
    (the forward plays' sum at rest, which the forward model subtracts)."""
    v = _poly_inverse_one(w2, coefs, scale) + shift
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


# --------------------------------------------------------------------------- flat blocks and chains


@njit(cache=True, inline="always")
def _s(slots, i):
    """Slot i of a (buffer, offsets) pair: a view, so kernels update the state in place.

    (One flat buffer rather than a tuple of arrays: indexing a tuple with a run-time index
    copies the whole tuple each time, which cost microseconds a sample.)
    """
    buffer, offsets = slots
    return buffer[offsets[i]:offsets[i + 1]]


@njit(cache=True, inline="always")
def _preisach_arrays(p, lay):
    """(levels, μ) of a flat Preisach block: views of p (layout: :func:`_hysteresis_step`)."""
    m = lay[0]
    return p[2:2 + m], p[2 + m:2 + m + m * (m + 1) // 2]


@njit(cache=True)
def _hysteresis_step(kind, p, s, lay, x):
    """One sample of a hysteresis block (forward or inverse) in its flat form.

    BW (both ways): p = [d, α·d, β, γ], s = [w1 or x, h, v]. GPI forward: lay = [n_r, n_c],
    p = [linear, scale, shift, r, w, coefs]; inverse: p = [scale, p′₀, shift, r′, w′, coefs];
    s = the play outputs (at rest: the model's memory at rest). Preisach (both ways): lay = [M], p = [p0 (linear), Δ (width), levels (M),
    μ (M(M+1)/2)], s = the hysteron states; the forward is :func:`~piezolab.hysteresis.kp_step`,
    the inverse :func:`~piezolab.hysteresis.kp_inverse_step` (the models' own recursions).
    NN: lay = [backlash, n_r, m+1, n_hidden, n], p = [bias, r, op_w, x_mean, x_scale,
    w_hidden (row by row), b_hidden, w_out, c], s = [op_y, prev, xh, ph, oh].
    """
    if kind == BW_FORWARD:
        return _bouc_wen_forward_step(p, s, x)
    if kind == BW_INVERSE:
        return _bouc_wen_inverse_step(p, s, x)
    if kind == GPI_FORWARD or kind == GPI_INVERSE:
        nr, nc = lay[0], lay[1]
        r, w, coefs = p[3:3 + nr], p[3 + nr:3 + 2 * nr], p[3 + 2 * nr:3 + 2 * nr + nc]
        if kind == GPI_FORWARD:
            return _gpi_forward_step(r, w, p[0], coefs, p[1], p[2], s, x)
        return _gpi_inverse_step(coefs, p[0], r, w, p[1], p[2], s, x)
    if kind == PREISACH_FORWARD or kind == PREISACH_INVERSE:
        levels, weights = _preisach_arrays(p, lay)
        if kind == PREISACH_FORWARD:
            return kp_step(levels, p[1], weights, p[0], s, x)
        return kp_inverse_step(levels, p[1], weights, p[0], s, x)
    backlash, nr, m1, nh, n = lay[0], lay[1], lay[2], lay[3], lay[4]
    a = 1
    r, op_w = p[a:a + nr], p[a + nr:a + 2 * nr]
    a += 2 * nr
    x_mean, x_scale = p[a:a + 2 * m1], p[a + 2 * m1:a + 4 * m1]
    a += 4 * m1
    w_hidden = p[a:a + nh * 2 * m1]
    a += nh * 2 * m1
    b_hidden, w_out, c = p[a:a + nh], p[a + nh:a + 2 * nh], p[a + 2 * nh:a + 2 * nh + n]
    op_y, prev, xh, ph, oh = s[:nr], s[nr:nr + 1], s[nr + 1:nr + 1 + m1], s[nr + 1 + m1:nr + 1 + 2 * m1], \
        s[nr + 1 + 2 * m1:nr + 1 + 2 * m1 + n]
    return _nn_step(x, backlash != 0, r, op_w, op_y, prev, xh, ph, x_mean, x_scale, w_hidden, b_hidden, w_out, c,
                    oh, p[0])


@njit(cache=True, inline="always")
def _int(value):
    """``value`` as an int64 variable, for a constant argument of a kernel that is not inlined.

    numba compiles a function anew for each literal integer it is called with (the type
    ``Literal[int](2)`` is not ``int64``): ``_inverse_chain_step(…, 2)`` from the IMC and
    ``(…, 3)`` from the ff-PID, or the Python steps' axis 0 beside the loops' computed axis,
    were compiled twice each on a cold cache.
    """
    return np.int64(value)


@njit(cache=True, inline="always")
def _copy(dst, src):
    """dst[:] = src for two arrays of one length, as a loop.

    (``dst[:] = src`` compiles numba's broadcasting with its shape-mismatch error, whose
    message formatting pulls in the unicode machinery: ~4 s of a cold compile for a copy.)
    """
    for i in range(dst.shape[0]):
        dst[i] = src[i]


@njit(cache=True)
def _trial(kind, p, s, saved, lay, x, target):
    _copy(s, saved)
    return _hysteresis_step(kind, p, s, lay, x) - target


@njit(cache=True)
def _illinois(kind, p, s, saved, lay, target, lo, f_lo, hi, f_hi, tol):
    """The input in the bracket [lo, hi] (residuals of opposite signs) whose step from ``saved``
    gives ``target``, by the Illinois method to ``tol`` (relative); the block left stepped with it.
    The one root finder of the controllers' inverses (:func:`_solve_input`, :func:`_solved_step`)."""
    side, mid = 0, hi
    for _ in range(200):
        if f_hi == 0.0:
            mid = hi
            break
        mid = (lo * f_hi - hi * f_lo) / (f_hi - f_lo)
        f_mid = _trial(kind, p, s, saved, lay, mid, target)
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
    _trial(kind, p, s, saved, lay, mid, target)
    return mid


@njit(cache=True)
def _solve_input(kind, p, s, saved, lay, target, x0, y0):
    """Re-take a flat block's step from its ``saved`` state with the input x that gives ``target``; return x.

    ``x0`` is an input already tried from the saved state, with output ``y0``. The output
    is taken as increasing in x (a hysteresis block or its inverse): the bracket grows by
    doubling from x0 (first step target − y0, slope 1) until it holds the target, then the
    Illinois method closes it (tolerance 1e−13, relative); the block is left stepped with
    the final x. Used at clamped samples only (each trial is a restore and a step).

    A Preisach inverse is not searched: its hysteron states are those of the forward
    operator it inverts, so the input that gives ``target`` is that operator's output at
    ``target`` from the saved states, one :func:`~piezolab.hysteresis.kp_step` that also
    leaves the states where the applied command takes them (exact, where the search would
    nest the inverse's own root finder in every trial).
    """
    if kind == PREISACH_INVERSE:
        _copy(s, saved)
        levels, weights = _preisach_arrays(p, lay)
        return kp_step(levels, p[1], weights, p[0], s, target)
    slope, tol = 1.0, 1e-13
    lo, f_lo = x0, y0 - target
    if f_lo == 0.0:
        _trial(kind, p, s, saved, lay, x0, target)
        return x0
    step = -f_lo / slope
    hi = x0 + step
    f_hi = _trial(kind, p, s, saved, lay, hi, target)
    bracketed = False
    for _ in range(60):
        if f_hi * f_lo <= 0.0:
            bracketed = True
            break
        lo, f_lo = hi, f_hi
        step *= 2.0
        hi = x0 + step
        f_hi = _trial(kind, p, s, saved, lay, hi, target)
    if not bracketed:
        _trial(kind, p, s, saved, lay, hi, target)
        return hi
    return _illinois(kind, p, s, saved, lay, target, lo, f_lo, hi, f_hi, tol)


@njit(cache=True)
def _widen(kind, p, s, saved, lay, target, x0, f0, direction, edge, step):
    """From x0 (residual f0) outwards in ``direction`` by doubling steps, up to ``edge``: the first
    crossing of the target, (True, a, f(a), b, f(b)); or (False, best x, its residual, ·, ·)."""
    a, fa = x0, f0
    best, f_best = x0, f0
    while True:
        b = x0 + direction * step
        if direction * (b - edge) >= 0.0:
            b = edge
        fb = _trial(kind, p, s, saved, lay, b, target)
        if fb * fa <= 0.0:
            return True, a, fa, b, fb
        if abs(fb) < abs(f_best):
            best, f_best = b, fb
        if b == edge:
            return False, best, f_best, b, fb
        a, fa = b, fb
        step *= 2.0


@njit(cache=True)
def _solved_step(kind, p, s, saved, lay, target, x0):
    """Ĥ⁻¹ of a forward block of ``kind`` at ``target``: the input x in [p[−2], p[−1]] with
    Ĥ(x) = target from the block's current state (saved into ``saved`` first), the block left
    stepped with x. G_c is then Ĝ_p⁻¹ exactly, where a separately fitted inverse (the paper's
    inverse network) is only near it.

    The search starts at ``x0`` (the last answer) and widens geometrically (from 1e−4 of the
    bounds' span) up to a bound, first towards the side an increasing Ĥ would have its answer
    on, then towards the other, so that it finds a crossing near x0; the Illinois method closes
    it (1e−13, relative). A forward network need not be monotone, nor reach every target in one
    sample (from rest it cannot jump to mid-stroke): with no crossing within the bounds the
    answer is the input tried that came closest — never an unbounded one.
    """
    lo_bound, hi_bound = p[p.shape[0] - 2], p[p.shape[0] - 1]
    _copy(saved, s)
    x0 = min(max(x0, lo_bound), hi_bound)
    f0 = _trial(kind, p, s, saved, lay, x0, target)
    if f0 == 0.0:
        return x0
    direction = -1.0 if f0 > 0.0 else 1.0
    step = 1e-4 * (hi_bound - lo_bound)
    found, a, fa, b, fb = _widen(kind, p, s, saved, lay, target, x0, f0, direction,
                                 hi_bound if direction > 0.0 else lo_bound, step)
    if not found:
        best, f_best = a, fa
        found, a, fa, b, fb = _widen(kind, p, s, saved, lay, target, x0, f0, -direction,
                                     lo_bound if direction > 0.0 else hi_bound, step)
        if not found:
            if abs(fa) < abs(f_best):
                best = a
            _trial(kind, p, s, saved, lay, best, target)
            return best
    return _illinois(kind, p, s, saved, lay, target, a, fa, b, fb, 1e-13)


@njit(cache=True, inline="always")
def _set_steady(b, a, z, gain, x):
    """The state z of a block b/a that has seen the constant input x forever (output ``gain``·x, gain = G(1))."""
    y = gain * x
    last = b.shape[0] - 1
    z[last - 1] = x * b[last] - y * a[last]
    for i in range(last - 2, -1, -1):
        z[i] = z[i + 1] + x * b[i + 1] - y * a[i + 1]


@njit(cache=True, inline="always")
def _ahead(ref, ist, preview, r):
    """r(k + preview) from the stored reference ``ref`` (its last value past the end), or r when holding.

    ``ist``'s IST_TRACKING says whether the reference is followed (not :meth:`hold`), IST_K
    is k (advanced here). See :class:`piezolab.control.base.PreviewReference`.
    """
    if ist[IST_TRACKING] == 0:
        return r
    i = ist[IST_K] + preview
    ist[IST_K] += 1
    return ref[i] if i < ref.shape[0] else ref[ref.shape[0] - 1]


@njit(cache=True)
def _inverse_chain_step(F, I, o, q, target, st, j):
    """G_c = L̂1⁻¹ Ĥ⁻¹ L̂2⁻¹ (XT eq. 26–28) stepped with the target for y(k + P); returns u(k).

    The states are saved first (``*_ZS``, ``CH_SS``) for :func:`_back_calculate`; the
    intermediate signals s2 (into Ĥ⁻¹), s1 (into L̂1⁻¹) go to st[j], st[j + 1].
    """
    _copy(_s(F, o + C2_ZS), _s(F, o + C2_Z))
    _copy(_s(F, o + CH_SS), _s(F, o + CH_S))
    _copy(_s(F, o + C1_ZS), _s(F, o + C1_Z))
    s2 = _lti_step(_s(F, o + C2_B), _s(F, o + C2_A), _s(F, o + C2_Z), target)
    kind = _s(I, q + I_CFG)[ICFG_H_INV_KIND]
    if kind > SOLVED:
        s1 = _solved_step(kind - SOLVED, _s(F, o + CH_P), _s(F, o + CH_S), _s(F, o + CH_SS), _s(I, q + CH_L), s2,
                          st[j + 1])
    else:
        s1 = _hysteresis_step(kind, _s(F, o + CH_P), _s(F, o + CH_S), _s(I, q + CH_L), s2)
    st[j], st[j + 1] = s2, s1
    return _lti_step(_s(F, o + C1_B), _s(F, o + C1_A), _s(F, o + C1_Z), s1)


@njit(cache=True)
def _back_calculate(F, I, o, q, u, st, j):
    """Redo the last :func:`_inverse_chain_step` so that it returns the clamped u (the IMC's anti-windup); the target that reaches it.

    Its states then describe the path the plant was really sent, so after a saturated start
    G_c stays the inverse of G_p (otherwise Ĥ⁻¹'s memory would follow the unreachable demand
    while Ĝ_p's Ĥ follows the applied command, and the IMC would keep the difference as a
    tracking error: 0.3 µm after pre-positioning from rest). L̂1⁻¹ and L̂2⁻¹ are inverted
    exactly (b[0] ≠ 0), Ĥ⁻¹ by :func:`_solve_input`.
    """
    z1 = _s(F, o + C1_Z)
    _copy(z1, _s(F, o + C1_ZS))
    s1 = (u - z1[0]) / _s(F, o + C1_B)[0]
    _lti_step(_s(F, o + C1_B), _s(F, o + C1_A), z1, s1)
    kind = _s(I, q + I_CFG)[ICFG_H_INV_KIND]
    if kind > SOLVED:  # Ĥ⁻¹ solves the forward block: the clamped path is its forward step
        _copy(_s(F, o + CH_S), _s(F, o + CH_SS))
        s2 = _hysteresis_step(kind - SOLVED, _s(F, o + CH_P), _s(F, o + CH_S), _s(I, q + CH_L), s1)
    else:
        s2 = _solve_input(kind, _s(F, o + CH_P), _s(F, o + CH_S), _s(F, o + CH_SS), _s(I, q + CH_L), s1, st[j], st[j + 1])
    z2 = _s(F, o + C2_Z)
    _copy(z2, _s(F, o + C2_ZS))
    target = (s2 - z2[0]) / _s(F, o + C2_B)[0]
    _lti_step(_s(F, o + C2_B), _s(F, o + C2_A), z2, target)
    return target


@njit(cache=True)
def _model_chain_step(F, I, o, q, u):
    """Ĝ_p (one sample of delay taken out, :class:`piezolab.control.imc.ModelChain`) with u(k): the model's y(k + 1)."""
    w1 = _lti_step(_s(F, o + P1_B), _s(F, o + P1_A), _s(F, o + P1_Z), u)
    w2 = _hysteresis_step(_s(I, q + I_CFG)[ICFG_H_KIND], _s(F, o + PH_P), _s(F, o + PH_S), _s(I, q + PH_L), w1)
    return _lti_step(_s(F, o + P2_B), _s(F, o + P2_A), _s(F, o + P2_Z), w2)


# --------------------------------------------------------------------------- controllers


@njit(cache=True, inline="always")
def _pid_law(kp, ki, kd, u_min, u_max, offset, st, ist, error):
    """The PID law of :mod:`piezolab.control.pid` with u_0 = ``offset``, clamped with conditional integration.

    st = [I, e_prev], ist[IST_FLAG] = "has a previous error" (updated here). At a limit the
    integral only takes the step's sum when the error points back from it. A NaN sum is
    returned before the integral takes it (the caller faults). The PID (offset: its bias)
    and the ff-PID (offset: the feedforward) share it; docs/stage-protocol.md §14 gives the
    order of operations, which a stage in another language reproduces bit for bit.
    """
    derivative = 0.0 if ist[IST_FLAG] == 0 else error - st[1]
    st[1] = error
    ist[IST_FLAG] = 1
    integral = st[0] + error
    u = offset + kp * error + ki * integral + kd * derivative
    if u != u:
        return u
    if u > u_max:
        u = u_max
        if error < 0:
            st[0] = integral
    elif u < u_min:
        u = u_min
        if error > 0:
            st[0] = integral
    else:
        st[0] = integral
    return u


@njit(cache=True, inline="always")
def _pid_step(cfg, st, ist, y, r):
    """:class:`~piezolab.control.pid.PID`: cfg = [kp, ki, kd, bias, u_min, u_max]; NaN only by overflow."""
    return _pid_law(cfg[0], cfg[1], cfg[2], cfg[4], cfg[5], cfg[3], st, ist, r - y)


@njit(cache=True)
def _imc_step(F, I, o, q, y, r):
    """One step of :class:`~piezolab.control.imc.IMCController` (XT Fig. 4, eq. 26–36; forms, preview: imc.py).

    d_m(k) = y(k) − y_p(k); the wanted target is r(k+p) − F(d_m) (two_dof) or F(r(k+p) − d_m)
    (one_dof), F starting in steady state at its first input when IST_FLAG is set. G_c is
    given the wanted target less the deficit D(k) that the last saturation left, which decays
    critically damped at λ = cfg[3]: D(k) = 2λ D(k−1) − λ² D(k−2) (the governor, imc.py). u =
    G_c(target), clamped to [u_min, u_max]; when clamped, G_c is back-calculated to the clamped
    value and D restarts at rest from the wanted target less the one the clamped u reaches
(bounded by the wanted target's distance from the last target G_c took). Ĝ_p
    then steps with the applied u. (u, False) with IST_FAULT = FAULT_NAN when G_c gives NaN.
    """
    cfg, st, icfg, ist = _s(F, o + CFG), _s(F, o + ST), _s(I, q + I_CFG), _s(I, q + I_ST)
    d_m = y - st[0]
    ahead = _ahead(_s(F, o + REF), ist, icfg[ICFG_PREVIEW], r)
    fb, fa, fz = _s(F, o + F_B), _s(F, o + F_A), _s(F, o + F_Z)
    if icfg[ICFG_TWO_DOF] == 1:
        if ist[IST_FLAG] == 1:
            _set_steady(fb, fa, fz, cfg[2], d_m)
        wanted = ahead - _lti_step(fb, fa, fz, d_m)
    else:
        x = ahead - d_m
        if ist[IST_FLAG] == 1:
            _set_steady(fb, fa, fz, cfg[2], x)
        wanted = _lti_step(fb, fa, fz, x)
    ist[IST_FLAG] = 0
    lam = cfg[3]
    deficit = 2.0 * lam * st[4] - lam * lam * st[5]
    target = wanted - deficit
    u = _inverse_chain_step(F, I, o, q, target, st, _int(2))
    u_min, u_max = cfg[0], cfg[1]
    if u > u_max or u < u_min:
        u = u_max if u > u_max else u_min
        reached = _back_calculate(F, I, o, q, u, st, _int(2))
        # Between 0 and the wanted target's distance from the last target G_c took: the next target lies
        # between the two, even when Ĥ⁻¹ cannot reach s1 and the back-calculated target is absurd.
        gap = wanted - st[6]
        deficit = min(max(wanted - reached, min(0.0, gap)), max(0.0, gap))
        st[5] = deficit  # the decay restarts at rest
        st[6] = reached
        ist[IST_SATURATED] += 1
    elif u != u:
        ist[IST_FAULT] = FAULT_NAN
        return u, False
    else:
        st[5] = st[4]
        st[6] = target
    st[4] = deficit
    st[0] = _model_chain_step(F, I, o, q, u)
    st[1] = d_m
    return u, True


@njit(cache=True)
def _ff_pid_step(F, I, o, q, y, r):
    """One step of :class:`~piezolab.control.feedforward.FeedforwardPID`: u = G_c(r(k+p)) + PID(r − y).

    The sum is clamped with the PID's conditional integration (:func:`_pid_law`). (u, False)
    with IST_FAULT = FAULT_NAN when it is NaN (G_c with no answer; the integral keeps its value).
    """
    cfg, st, icfg, ist = _s(F, o + CFG), _s(F, o + ST), _s(I, q + I_CFG), _s(I, q + I_ST)
    ahead = _ahead(_s(F, o + REF), ist, icfg[ICFG_PREVIEW], r)
    u_ff = _inverse_chain_step(F, I, o, q, ahead, st, _int(3))
    u = _pid_law(cfg[0], cfg[1], cfg[2], cfg[3], cfg[4], u_ff, st, ist, r - y)
    if u != u:
        ist[IST_FAULT] = FAULT_NAN
        return u, False
    st[2] = u_ff
    return u, True


@njit(cache=True, inline="always")
def _finite_inputs(I, q, y, r):
    """True when y and r are both finite; else IST_FAULT = FAULT_INPUT (nothing else changes)."""
    if math.isfinite(y) and math.isfinite(r):
        return True
    _s(I, q + I_ST)[IST_FAULT] = FAULT_INPUT
    return False


@njit(cache=True, inline="always")
def _pid_controller_step(F, I, o, q, y, r):
    """One step of :class:`~piezolab.control.pid.PID` in its slots: (u, False) with IST_FAULT = FAULT_NAN on NaN."""
    ist = _s(I, q + I_ST)
    u = _pid_step(_s(F, o + CFG), _s(F, o + ST), ist, y, r)
    if u != u:
        ist[IST_FAULT] = FAULT_NAN
        return u, False
    return u, True


@njit(cache=True)
def controller_step(kind, F, I, c, y, r):
    """u(k) of loop axis c's controller for y(k), r(k); False: the controller failed, why in ``I_ST[IST_FAULT]``.

    A non-finite y or r fails before anything changes (the Controller protocol's faults).
    The loops' dispatch on the kind at run time: a loop kernel compiles every controller
    (once, in this function: the loops call it rather than inline it).
    """
    o, q = c * N_FLOAT_SLOTS, c * N_INT_SLOTS
    if not _finite_inputs(I, q, y, r):
        return math.nan, False
    if kind == PID:
        return _pid_controller_step(F, I, o, q, y, r)
    if kind == IMC:
        return _imc_step(F, I, o, q, y, r)
    return _ff_pid_step(F, I, o, q, y, r)


# One kernel per kind for a controller stepped from Python (KernelState.step, the compiled
# stepper): a PID's first step compiles the PID's law only, not the IMC's and ff-PID's chains
# with every hysteresis family (that took 33 s on a cold cache, for every kind). The slots come
# as four arrays rather than two tuples: numba types array arguments in C but tuples in Python,
# which made the call cost more than the step. The arithmetic is controller_step's, bit for bit.


@njit(cache=True)
def step_pid(f_buffer, f_offsets, i_buffer, i_offsets, y, r):
    """:func:`controller_step` of one PID, called from Python."""
    F, I = (f_buffer, f_offsets), (i_buffer, i_offsets)
    if not _finite_inputs(I, 0, y, r):
        return math.nan, False
    first = _int(0)  # axis 0's slots
    return _pid_controller_step(F, I, first, first, y, r)


@njit(cache=True)
def step_imc(f_buffer, f_offsets, i_buffer, i_offsets, y, r):
    """:func:`controller_step` of one IMC, called from Python."""
    F, I = (f_buffer, f_offsets), (i_buffer, i_offsets)
    if not _finite_inputs(I, 0, y, r):
        return math.nan, False
    first = _int(0)  # axis 0's slots
    return _imc_step(F, I, first, first, y, r)


@njit(cache=True)
def step_ff_pid(f_buffer, f_offsets, i_buffer, i_offsets, y, r):
    """:func:`controller_step` of one feedforward-PID, called from Python."""
    F, I = (f_buffer, f_offsets), (i_buffer, i_offsets)
    if not _finite_inputs(I, 0, y, r):
        return math.nan, False
    first = _int(0)  # axis 0's slots
    return _ff_pid_step(F, I, first, first, y, r)


STEP_KERNELS = {PID: step_pid, IMC: step_imc, FF_PID: step_ff_pid}


# --------------------------------------------------------------------------- blocks


class _Block:
    """A block's state arrays (``_states``) and their values at rest (``_rest``: zeros but for
    a hysteresis memory that is not, :class:`_GPIBlock`'s)."""

    __slots__ = ("_states", "_rest")

    def _init_states(self, *states: np.ndarray) -> None:
        self._states = states
        self._rest = tuple(x.copy() for x in states)

    def reset(self) -> None:
        for x, rest in zip(self._states, self._rest):
            x[:] = rest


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
        _set_steady(self.b, self.a, self.z, self.static_gain, x)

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
    """:class:`GeneralizedPIHysteresis` or its inverse one sample at a time, the plays started
    from the model's memory at rest (``rest_memory``), as ``simulate`` starts them."""

    __slots__ = ("model", "r", "w", "coefs", "y", "inverse", "p_inv", "shift")

    def __init__(self, model, inverse: bool) -> None:
        self.model, self.inverse = model, inverse
        self.coefs = np.asarray(model.coefs, dtype=np.float64)
        if inverse:
            self.r, self.w, self.p_inv, rest, self.shift = model.inverse_plays()
            self.y = np.array(rest, dtype=np.float64)
        else:
            self.r = np.asarray(model.thresholds, dtype=np.float64)
            self.w = np.asarray(model.weights, dtype=np.float64)
            self.y = model.rest_memory * self.r
            self.shift = float(self.w @ self.y)
        self._init_states(self.y)

    def step(self, x: float) -> float:
        m = self.model
        if self.inverse:
            return _gpi_inverse_step(self.coefs, m.v_scale, self.r, self.w, self.p_inv, self.shift, self.y, x)
        return _gpi_forward_step(self.r, self.w, m.linear, self.coefs, m.v_scale, self.shift, self.y, x)


class _PreisachBlock(_Block):
    """:class:`PreisachHysteresis` (``inverse`` False) or :class:`PreisachInverse` one sample at a time.

    The state is the M(M+1)/2 hysteron states (rest: zeros, as ``simulate`` starts), stepped
    by the models' own kernels, :func:`~piezolab.hysteresis.kp_step` and
    :func:`~piezolab.hysteresis.kp_inverse_step`, so a path stepped here is ``simulate``'s bit for bit.
    """

    __slots__ = ("levels", "width", "weights", "linear", "s", "inverse", "_kernel")

    def __init__(self, model, inverse: bool) -> None:
        self.inverse = inverse
        self._kernel = kp_inverse_step if inverse else kp_step
        self.levels = np.ascontiguousarray(model.levels, dtype=np.float64)
        self.width, self.linear = float(model.width), float(model.linear)
        self.weights = np.ascontiguousarray(model.weights, dtype=np.float64)
        self.s = np.zeros(len(self.weights))
        self._init_states(self.s)

    def step(self, x: float) -> float:
        return self._kernel(self.levels, self.width, self.weights, self.linear, self.s, x)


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



class _SolvedBlock(_Block):
    """Ĥ⁻¹ as the per-sample solution of a forward hysteresis block (kind ``SOLVED`` + its kind, :func:`_solved_step`)."""

    __slots__ = ("kind", "p", "s", "saved", "lay", "x")

    def __init__(self, forward: _Block, bounds: tuple[float, float]) -> None:
        kind, p, self.s, self.lay = flat_hysteresis(forward)
        self.p = np.concatenate([p, _f(bounds)])  # the forward block's constants, then the search's bounds
        self.kind, self.saved, self.x = SOLVED + kind, np.zeros_like(self.s), np.zeros(1)
        self.x[0] = 0.5 * (bounds[0] + bounds[1])
        self._init_states(self.s, self.x)

    def step(self, target: float) -> float:
        self.x[0] = _solved_step(self.kind - SOLVED, self.p, self.s, self.saved, self.lay, target, self.x[0])
        return float(self.x[0])


def solved_inverse(model, bounds: tuple[float, float]) -> _SolvedBlock:
    """The per-sample block of Ĥ⁻¹ found by solving the forward model ``model`` (any hysteresis
    family) for an input within ``bounds`` (:func:`_solved_step`)."""
    if not (math.isfinite(bounds[0]) and math.isfinite(bounds[1]) and bounds[0] < bounds[1]):
        raise ValueError(f"h_inverse: the search's bounds must be finite and increasing, got {bounds!r}")
    return _SolvedBlock(block_for(model), bounds)

# --------------------------------------------------------------------------- controllers' state


NON_FINITE_INPUT = "the measurement or the reference is not finite"


def non_finite_input(name: str) -> str:
    """The fault message of a ``step`` given a non-finite y or r (:class:`piezolab.control.base.Controller`)."""
    return f"{name}: {NON_FINITE_INPUT}"


def _f(values) -> np.ndarray:
    return np.array(values, dtype=np.float64).reshape(-1)


def _i(values) -> np.ndarray:
    return np.array(values, dtype=np.int64).reshape(-1)


def empty_slots() -> tuple[list[np.ndarray], list[np.ndarray]]:
    """A controller's ``N_FLOAT_SLOTS`` float and ``N_INT_SLOTS`` int slots, all empty (to be filled)."""
    return [np.zeros(0)] * N_FLOAT_SLOTS, [np.zeros(0, dtype=np.int64)] * N_INT_SLOTS


def flat(arrays: list[np.ndarray], dtype) -> tuple[np.ndarray, np.ndarray]:
    """(one buffer holding copies of ``arrays`` back to back, the offsets of each): a kernel's slots."""
    offsets = np.zeros(len(arrays) + 1, dtype=np.int64)
    offsets[1:] = np.cumsum([len(a) for a in arrays])
    buffer = np.concatenate([np.asarray(a, dtype=dtype) for a in arrays]) if arrays else np.zeros(0, dtype)
    return buffer.astype(dtype), offsets


def flat_hysteresis(block) -> tuple[int, np.ndarray, np.ndarray, np.ndarray]:
    """(kind, P, S, L) of a per-sample hysteresis block, its state copied (layouts: :func:`_hysteresis_step`)."""
    if isinstance(block, _BoucWenBlock):
        kind = BW_FORWARD if block._kernel is _bouc_wen_forward_step else BW_INVERSE
        return kind, _f(block.p), _f(block.s), _i([0])
    if isinstance(block, _GPIBlock):
        m = block.model
        head = [m.v_scale, block.p_inv, block.shift] if block.inverse else [m.linear, m.v_scale, block.shift]
        p = np.concatenate([_f(head), _f(block.r), _f(block.w), _f(block.coefs)])
        return (GPI_INVERSE if block.inverse else GPI_FORWARD), p, _f(block.y), _i([len(block.r), len(block.coefs)])
    if isinstance(block, _PreisachBlock):
        p = np.concatenate([_f([block.linear, block.width]), _f(block.levels), _f(block.weights)])
        return (PREISACH_INVERSE if block.inverse else PREISACH_FORWARD), p, _f(block.s), _i([len(block.levels)])
    if isinstance(block, _SolvedBlock):
        return block.kind, block.p.copy(), block.s.copy(), block.lay.copy()
    if isinstance(block, _NNBlock):
        (r, op_w, op_y, prev, xh, ph, x_mean, x_scale, w_hidden, b_hidden, w_out, c, oh) = block.args
        p = np.concatenate([_f([block.bias]), r, op_w, x_mean, x_scale, w_hidden, b_hidden, w_out, c])
        s = np.concatenate([op_y, prev, xh, ph, oh])
        return NN, p, s, _i([int(block.backlash), len(r), len(xh), len(b_hidden), len(oh)])
    raise TypeError(f"no flat form for the hysteresis block {type(block).__name__}")


def lti_slots(block: LTIBlock, floats: list[np.ndarray], b: int, a: int, z: int, saved: int | None = None) -> None:
    """An :class:`LTIBlock`'s coefficients and state into slots ``b``, ``a``, ``z`` (and a saved copy's, ``saved``)."""
    floats[b], floats[a], floats[z] = _f(block.b), _f(block.a), _f(block.z)
    if saved is not None:
        floats[saved] = np.zeros_like(floats[z])


class KernelState:
    """A controller's constants and state: the slot arrays its kernel (:data:`STEP_KERNELS`) steps, in two flat buffers.

    Built from the slot lists at rest (:func:`empty_slots`, filled); :meth:`reset` goes
    back to that. :meth:`slots` are views of the buffers (the controller's own arrays,
    which a compiled loop copies when it packs its axes). ``name`` and ``nan_message``
    give the protocol's fault messages (:meth:`fault`).
    """

    __slots__ = ("kind", "name", "nan_message", "floats", "ints", "_rest", "_kernel", "_args", "_ist")

    def __init__(self, kind: int, name: str, nan_message: str, floats: list[np.ndarray],
                 ints: list[np.ndarray]) -> None:
        self.kind, self.name, self.nan_message = kind, name, nan_message
        self.floats, self.ints = flat(floats, np.float64), flat(ints, np.int64)
        self._rest = (self.floats[0].copy(), self.ints[0].copy())
        self._kernel = STEP_KERNELS[kind]
        self._args = (*self.floats, *self.ints)  # built once: the arrays are updated in place
        self._ist = self.int_slot(I_ST)

    def float_slot(self, slot: int) -> np.ndarray:
        buffer, offsets = self.floats
        return buffer[offsets[slot]:offsets[slot + 1]]

    def int_slot(self, slot: int) -> np.ndarray:
        buffer, offsets = self.ints
        return buffer[offsets[slot]:offsets[slot + 1]]

    def slots(self) -> tuple[list[np.ndarray], list[np.ndarray]]:
        return [self.float_slot(j) for j in range(N_FLOAT_SLOTS)], [self.int_slot(j) for j in range(N_INT_SLOTS)]

    def reset(self) -> None:
        self.floats[0][:] = self._rest[0]
        self.ints[0][:] = self._rest[1]

    def step(self, y: float, r: float) -> float:
        """u(k) for y(k), r(k) (one kernel call); a fault raises the protocol's :class:`FloatingPointError`."""
        u, ok = self._kernel(*self._args, float(y), float(r))
        if not ok:
            raise FloatingPointError(self.fault(self._ist))
        return u

    def fault(self, int_state: np.ndarray) -> str:
        """The message of the fault a kernel reported, from the controller's ``I_ST`` slot (``IST_FAULT``)."""
        if int_state[IST_FAULT] == FAULT_INPUT:
            return non_finite_input(self.name)
        return self.nan_message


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
    if isinstance(model, PreisachHysteresis):
        return _PreisachBlock(model, inverse=False)
    if isinstance(model, PreisachInverse):
        return _PreisachBlock(model, inverse=True)
    if isinstance(model, ExpandedInputNNHysteresis):
        return _NNBlock(model)
    raise TypeError(f"block_for: no per-sample form for {type(model).__name__}")

