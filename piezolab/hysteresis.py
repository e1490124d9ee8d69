"""Hysteresis operators as pure functions: arrays of a sampled input path in, outputs out.

=============================  =========================================================  ===============
function                       operator                                                   reference
=============================  =========================================================  ===============
:func:`play`                   y(k) = max(x(k) − r, min(x(k) + r, y(k−1)))                 PI / XT §3, [5]
:func:`backlash_inverse`       x(k) = y(k) + r·sign(Δy(k)),  x(k−1) when Δy(k) = 0         XT §4.1, [13]
:func:`elementary_hysteresis`  f = f(x_e) ± (x − x_e)² (rising / falling)                  CC eq. 17
:func:`dahl_operator`          f ← s − (s − f)·e^(−|Δx|/ℓ), s = sign(Δx)                    Dahl 1968
:func:`bouc_wen`               w2 = d·w1 − h, rate-independent Bouc–Wen h                  PLANT.md
:func:`pi_operator`            v = p0·x + Σ wᵢ play_{rᵢ}(x)                                 Prandtl–Ishlinskii
:func:`pi_inverse_parameters`  (r′, w′, p0′) of PI⁻¹, from the initial loading curve       Kuhnen 2003
:func:`pi_inverse`             x = PI⁻¹[v]
:func:`poly_inverse`           v = g⁻¹(z), g(v) = v + V Σ cⱼ (v/V)^(j+1) (generalised PI)  Al Janaideh 2009
:func:`kp_operator`            w = p0·x + Σ μ_ij s_ij, ramp hysterons on a grid            Preisach / KP
:func:`kp_inverse`             x = KP⁻¹[w], exact per sample (Newton on the pieces)
=============================  =========================================================  ===============

All of them are rate independent: they depend on the path of the input only, so
sampling the same path more densely (adding points on the monotone pieces between
samples) leaves the output at the original instants unchanged. Each state starts at the
instant before sample 0 (``y0``, ``x0``, ``f0``), so a record from rest uses 0 there.
The recursions are compiled with numba (a hysteresis recursion cannot be vectorised
over time).
"""

from __future__ import annotations

import math

import numba
import numpy as np

__all__ = [
    "backlash_inverse",
    "bouc_wen",
    "elementary_hysteresis",
    "kp_hysterons",
    "kp_inverse",
    "kp_inverse_step",
    "kp_operator",
    "kp_step",
    "pi_inverse",
    "pi_inverse_rest",
    "play_from_rest",
    "pi_inverse_parameters",
    "pi_operator",
    "bouc_wen_h",
    "bouc_wen_increment",
    "dahl_increment",
    "dahl_operator",
    "play",
    "poly_inverse",
    "poly_out",
    "poly_slope",
]


# --------------------------------------------------------------------------- kernels


@numba.njit(cache=True)
def _relax(h0, a, c, lam):
    """h after a path length λ of h' = a − c·h from h0 (exact; c = 0: a straight line)."""
    if c == 0.0:
        return h0 + a * lam
    return h0 + (a - c * h0) * (-math.expm1(-c * lam)) / c


@numba.njit(cache=True)
def bouc_wen_increment(h, dw, alpha_d, beta, gamma):
    """The Bouc–Wen state h after a monotone input increment dw, integrated exactly.

    dh = αd·dw − β|dw|h − γ·dw|h| along a path of length λ = |dw| in direction s = sign(dw)
    is h' = s·αd − c·h with c = β + γ where s·h ≥ 0 (towards saturation) and c = β − γ where
    s·h < 0 (h returns towards 0 first); in the second case the increment is split at the
    path length λ₀ where h reaches 0: h(λ₀) = 0 gives λ₀ = log1p(−c·h/a)/c (λ₀ = −h/a for
    c = 0). Written for the models (the plants integrate their
    own, from the physics: the two share no code).
    """
    if dw == 0.0:
        return h
    s = 1.0 if dw > 0.0 else -1.0
    lam = abs(dw)
    a = s * alpha_d
    if s * h >= 0.0:
        return _relax(h, a, beta + gamma, lam)
    c = beta - gamma
    # Does h reach 0 within this increment? Only if it is heading there (a·s > 0 pulls towards
    # the direction of motion, and h lies on the other side).
    crossing = -1.0
    if a != 0.0 and (a - c * h) * s > 0.0:
        if c == 0.0:
            crossing = -h / a
        else:
            ratio = -c * h / a
            if ratio > -1.0:
                crossing = math.log1p(ratio) / c
    if crossing >= 0.0 and lam > crossing:
        return _relax(0.0, a, beta + gamma, lam - crossing)
    return _relax(h, a, c, lam)


@numba.njit(cache=True)
def _bouc_wen_kernel(w1, h0, alpha_d, beta, gamma):
    h = np.empty(w1.shape[0])
    if w1.shape[0] == 0:
        return h
    h[0] = h0
    for i in range(1, w1.shape[0]):
        h[i] = bouc_wen_increment(h[i - 1], w1[i] - w1[i - 1], alpha_d, beta, gamma)
    return h


@numba.njit(cache=True)
def _play_kernel(x, r, y0):
    n, m = x.shape[0], r.shape[0]
    out = np.empty((n, m))
    y = y0.copy()
    for k in range(n):
        for j in range(m):
            y[j] = max(x[k] - r[j], min(x[k] + r[j], y[j]))
            out[k, j] = y[j]
    return out


@numba.njit(cache=True)
def _backlash_inverse_kernel(y, r, y0, x0):
    n, m = y.shape[0], r.shape[0]
    out = np.empty((n, m))
    x = x0.copy()
    prev = y0
    for k in range(n):
        step = y[k] - prev
        for j in range(m):
            if step > 0.0:
                x[j] = y[k] + r[j]
            elif step < 0.0:
                x[j] = y[k] - r[j]
            out[k, j] = x[j]
        prev = y[k]
    return out


@numba.njit(cache=True)
def _elementary_kernel(x, x0, f0):
    n = x.shape[0]
    out = np.empty(n)
    direction = 0.0  # sign of the current monotone piece; 0 until the input first moves
    x_e, f_e = x0, f0  # dominant extremum and the output there
    prev, f = x0, f0
    for k in range(n):
        step = x[k] - prev
        if step != 0.0:
            s = 1.0 if step > 0.0 else -1.0
            if s != direction:  # prev was a turning point: it becomes the dominant extremum
                x_e, f_e = prev, f
                direction = s
            d = x[k] - x_e
            f = f_e + s * d * d
        out[k] = f
        prev = x[k]
    return out


@numba.njit(cache=True)
def dahl_increment(f, step, decay):
    """One step of the Dahl operator: ``f`` after the input moved by ``step`` (``decay`` = 1/ℓ)."""
    if step == 0.0:
        return f
    s = 1.0 if step > 0.0 else -1.0
    return s - (s - f) * math.exp(-abs(step) * decay)


@numba.njit(cache=True)
def _dahl_kernel(x, x0, f0, decay):
    n = x.shape[0]
    out = np.empty(n)
    prev, f = x0, f0
    for k in range(n):
        f = dahl_increment(f, x[k] - prev, decay)
        out[k] = f
        prev = x[k]
    return out


# --------------------------------------------------------------------------- output polynomial


@numba.njit(cache=True)
def poly_out(v, coefs, scale):
    """g(v) = v + V Σⱼ cⱼ (v/V)^(j+1), j = 1…: the generalised PI model's output map (one sample)."""
    z = v / scale
    out = v
    power = z
    for c in coefs:
        power = power * z
        out = out + scale * c * power
    return out


@numba.njit(cache=True)
def poly_slope(v, coefs, scale):
    """g'(v)."""
    z = v / scale
    out = 1.0
    power = 1.0
    for j in range(coefs.shape[0]):
        power = power * z
        out = out + (j + 2) * coefs[j] * power
    return out


@numba.njit(cache=True)
def _branch_end(coefs, scale, direction):
    """The end of g's increasing branch through 0 towards ``direction`` (±1): where g' = 0,
    or ±1e3·V when g' stays positive that far (g(0) = 0, g'(0) = 1)."""
    inside, step = 0.0, 0.5 * scale * direction
    outside = inside
    while True:
        trial = inside + step
        if abs(trial) > 1e3 * scale:
            return direction * 1e3 * scale
        if poly_slope(trial, coefs, scale) <= 0.0:
            outside = trial
            break
        inside, step = trial, 2.0 * step
    for _ in range(200):
        middle = 0.5 * (inside + outside)
        if middle == inside or middle == outside:
            break
        if poly_slope(middle, coefs, scale) > 0.0:
            inside = middle
        else:
            outside = middle
    return inside


@numba.njit(cache=True)
def poly_reach(coefs, scale):
    """(g(lo), g(hi)): the outputs g's increasing branch through 0, [lo, hi], can give."""
    return (poly_out(_branch_end(coefs, scale, -1.0), coefs, scale),
            poly_out(_branch_end(coefs, scale, 1.0), coefs, scale))


@numba.njit(cache=True)
def _poly_inverse_on_branch(z, coefs, scale):
    lo, hi = _branch_end(coefs, scale, -1.0), _branch_end(coefs, scale, 1.0)
    if z <= poly_out(lo, coefs, scale):
        return lo
    if z >= poly_out(hi, coefs, scale):
        return hi
    for _ in range(200):
        middle = 0.5 * (lo + hi)
        if middle == lo or middle == hi:
            break
        if poly_out(middle, coefs, scale) < z:
            lo = middle
        else:
            hi = middle
    return 0.5 * (lo + hi)


@numba.njit(cache=True)
def poly_inverse_one(z, coefs, scale):
    """v = g⁻¹(z) on g's increasing branch through 0, saturated at the branch's ends.

    Newton from v = z (g(v) ≈ v near 0); where it does not end on the branch (g' ≤ 0
    there, no finite root, or the root misses z: a z beyond what g gives, or a start past
    the branch's end) v is found by bisection on the branch instead, and a z beyond its
    reach gives the end nearest to it — the closest output the model can give.
    """
    if coefs.shape[0] == 0:
        return z
    v = z
    for _ in range(100):
        slope = poly_slope(v, coefs, scale)
        step = (poly_out(v, coefs, scale) - z) / (slope if slope > 1e-6 else 1e-6)
        v = v - step
        if abs(step) <= 1e-14 * (1.0 + abs(v)):
            break
    if math.isfinite(v) and poly_slope(v, coefs, scale) > 0.0 \
            and abs(poly_out(v, coefs, scale) - z) <= 1e-9 * (scale + abs(z)):
        return v
    return _poly_inverse_on_branch(z, coefs, scale)


@numba.njit(cache=True)
def _poly_inverse_kernel(z, coefs, scale):
    out = np.empty(z.shape[0])
    for k in range(z.shape[0]):
        out[k] = poly_inverse_one(z[k], coefs, scale)
    return out


def poly_inverse(z, coefs, scale: float) -> np.ndarray:
    """:func:`poly_inverse_one` along a path ``z`` (``coefs`` c₁…, ``scale`` V > 0)."""
    return _poly_inverse_kernel(np.ascontiguousarray(z, dtype=np.float64),
                                np.ascontiguousarray(coefs, dtype=np.float64), float(scale))


# --------------------------------------------------------------------------- helpers


def _path(x, name: str) -> np.ndarray:
    x = np.ascontiguousarray(x, dtype=np.float64)
    if x.ndim != 1:
        raise ValueError(f"{name}: a 1-D sampled path is required, got shape {x.shape}")
    if not np.all(np.isfinite(x)):
        raise ValueError(f"{name}: samples must be finite")
    return x


def _thresholds(r) -> tuple[np.ndarray, bool]:
    scalar = np.ndim(r) == 0
    r = np.ascontiguousarray(np.atleast_1d(r), dtype=np.float64)
    if r.ndim != 1:
        raise ValueError(f"r: a scalar or 1-D array of thresholds is required, got shape {r.shape}")
    if not np.all(np.isfinite(r)) or np.any(r < 0.0):
        bad = r[~(np.isfinite(r) & (r >= 0.0))][0]
        raise ValueError(f"r: thresholds must be finite and >= 0, got {bad!r}")
    return r, scalar


def play_from_rest(x, r, rest_memory: float) -> np.ndarray:
    """Plays started from the memory ρ·rᵢ, less that memory: Fᵢ[x; ρ·rᵢ] − ρ·rᵢ (0 at rest).

    The generalised PI's plays (:class:`~piezolab.models.hysteresis_models.GeneralizedPIHysteresis`,
    ``rest_memory`` ρ); ρ = 0 is :func:`play` from rest.
    """
    r = np.asarray(r, dtype=np.float64)
    rest = rest_memory * r
    return play(x, r, rest) - rest


def _per_threshold(value, m: int, name: str) -> np.ndarray:
    value = np.ascontiguousarray(np.broadcast_to(np.asarray(value, dtype=np.float64), (m,)))
    if not np.all(np.isfinite(value)):
        raise ValueError(f"{name}: initial states must be finite")
    return value.copy()


# --------------------------------------------------------------------------- operators


def play(x, r, y0=0.0) -> np.ndarray:
    """Play (backlash) operator of threshold r along the sampled input path ``x``.

    .. math::

        y(k) = \\max\\bigl(x(k) - r,\\ \\min(x(k) + r,\\ y(k-1))\\bigr),\\qquad y(-1) = y_0

    The output follows the input at distance r once the input has moved 2r from a turning
    point and holds in between, so ``|y − x| ≤ r`` always; ``r = 0`` is the identity.
    This is the elementary operator of the Prandtl–Ishlinskii model (XT ref. [5]) and of
    XT's hysteretic operator ψ (a sum of 10 plays, §3).

    Parameters
    ----------
    x : array_like, shape (n,)
        Input path.
    r : float or array_like, shape (m,)
        Thresholds, >= 0.
    y0 : float or array_like, shape (m,)
        Output before sample 0 (0 from rest).

    Returns
    -------
    ndarray, shape (n,) for a scalar ``r``, (n, m) otherwise.
    """
    x = _path(x, "x")
    r, scalar = _thresholds(r)
    out = _play_kernel(x, r, _per_threshold(y0, r.shape[0], "y0"))
    return out[:, 0] if scalar else out


def backlash_inverse(y, r, y0=None, x0=None) -> np.ndarray:
    """Backlash-inverse operator: the input that makes a play of threshold r output ``y``.

    .. math::

        x(k) = \\begin{cases} y(k) + r, & y(k) > y(k-1) \\\\ y(k) - r, & y(k) < y(k-1) \\\\
               x(k-1), & y(k) = y(k-1) \\end{cases}

    (Tao & Kokotović, XT ref. [13]): the input jumps across the dead band at once, so the
    play moves with it. It is a right inverse of :func:`play`:
    ``play(backlash_inverse(y, r, y0, x0), r, y0) == y`` for any ``y`` (with
    ``|x0 − y0| ≤ r``), and ``backlash_inverse(play(x, r, y0), r, y0, x0) == x`` on the
    inputs it can produce. XT §4.1 builds the hysteresis inverse network's operator
    Ψ⁻¹ from these.

    Parameters
    ----------
    y : array_like, shape (n,)
        Desired play output.
    r : float or array_like, shape (m,)
        Thresholds, >= 0.
    y0 : float, optional
        y before sample 0 (default ``y[0]``: the first sample is not a move).
    x0 : float or array_like, shape (m,), optional
        x before sample 0 (default ``y0``, the middle of the dead band).

    Returns
    -------
    ndarray, shape (n,) for a scalar ``r``, (n, m) otherwise.
    """
    y = _path(y, "y")
    r, scalar = _thresholds(r)
    y0 = float(y[0] if y0 is None and y.shape[0] else (0.0 if y0 is None else y0))
    x0 = _per_threshold(y0 if x0 is None else x0, r.shape[0], "x0")
    out = _backlash_inverse_kernel(y, r, y0, x0)
    return out[:, 0] if scalar else out


def elementary_hysteresis(x, x0=0.0, f0=0.0) -> np.ndarray:
    """Elementary hysteresis operator of CC eq. 17 with the monotone curve x².

    .. math::

        f[x(k)] = \\begin{cases} f(x_e) + (x(k) - x_e)^2, & x \\text{ rising} \\\\
                  f(x_e) - (x_e - x(k))^2, & x \\text{ falling} \\end{cases}

    x_e is the dominant extremum (the latest turning point of the input before k) and
    f(x_e) the operator's output there, so the output is continuous and remembers only
    the last extremum. The path starts at ``x0`` with output ``f0`` (both 0 from rest);
    ``x0`` is the first x_e. A sample equal to the previous one holds the output and
    the direction.
    """
    x = _path(x, "x")
    return _elementary_kernel(x, float(x0), float(f0))


def dahl_operator(x, length: float, x0=0.0, f0=0.0) -> np.ndarray:
    """Dahl's exponential hysteresis operator of length ``length`` (in the unit of x).

    .. math::

        f(k) = s - (s - f(k-1))\\,e^{-|x(k) - x(k-1)|/\\ell},\\qquad s = \\operatorname{sign}(x(k) - x(k-1))

    After a reversal f approaches ±1 exponentially along the path, over a few ℓ: at
    constant speed this is the bristle state of the LuGre and Dahl friction models (its
    steady state h/g), which makes it a feature friction is nearly linear in
    (:mod:`piezolab.identify.friction` fits ℓ from a record; the compound controller's
    ``inputs = "dahl"`` uses it). The path starts at ``x0`` with output ``f0``.
    """
    if not (isinstance(length, int | float) and math.isfinite(length) and length > 0):
        raise ValueError(f"dahl_operator.length: must be a finite number > 0, got {length!r}")
    x = _path(x, "x")
    return _dahl_kernel(x, float(x0), float(f0), 1.0 / float(length))


def bouc_wen_h(w1, d: float, alpha: float, beta: float, gamma: float, h0: float = 0.0) -> np.ndarray:
    """The Bouc–Wen state h along the sampled path ``w1`` (h[0] = h0 at w1[0]), each increment
    exact (:func:`bouc_wen_increment`)."""
    w1 = _path(w1, "w1")
    return _bouc_wen_kernel(w1, float(h0), float(alpha) * float(d), float(beta), float(gamma))


def bouc_wen(w1, d: float, alpha: float, beta: float, gamma: float, h0: float = 0.0) -> np.ndarray:
    """Rate-independent Bouc–Wen hysteresis w1 → w2.

    .. math::

        dh = \\alpha d\\,dw_1 - \\beta |dw_1| h - \\gamma\\,dw_1 |h|,\\qquad w_2 = d\\,w_1 - h

    integrated exactly along each sampled increment (:func:`bouc_wen_increment`: the models'
    own integrator, independent of the plants'; the two agree to rounding, which
    ``tests/unit/test_hysteresis.py`` checks). ``h[0] = h0`` at ``w1[0]``: a record from rest
    starts at w1 = 0.
    """
    w1 = _path(w1, "w1")
    return d * w1 - bouc_wen_h(w1, d, alpha, beta, gamma, h0)


# --------------------------------------------------------------------------- Prandtl–Ishlinskii


def _pi_terms(thresholds, weights, linear) -> tuple[np.ndarray, np.ndarray]:
    """Sorted thresholds with the linear term folded into r = 0 (a play of r = 0 is x)."""
    r, _ = _thresholds(thresholds)
    w = np.atleast_1d(np.asarray(weights, dtype=np.float64))
    if w.shape != r.shape:
        raise ValueError(f"weights: one weight per threshold is required, got {w.shape} for {r.shape}")
    if not np.all(np.isfinite(w)) or not np.isfinite(linear):
        raise ValueError("weights, linear: must be finite")
    r, w = np.concatenate([[0.0], r]), np.concatenate([[float(linear)], w])
    order = np.argsort(r, kind="stable")
    r, w = r[order], w[order]
    # equal thresholds are one play: merge them so every loading-curve piece has length > 0
    r, first = np.unique(r, return_index=True)
    return r, np.add.reduceat(w, first)


def pi_operator(x, thresholds, weights, linear: float = 0.0, y0=0.0) -> np.ndarray:
    """Prandtl–Ishlinskii operator: a weighted sum of plays plus a linear term.

    .. math::

        v(k) = p_0\\, x(k) + \\sum_{i=1}^{m} w_i\\, F_{r_i}[x](k)

    with F_r the :func:`play` of threshold r started at ``y0`` (0 from rest). From rest
    its initial loading curve (x rising from 0) is the piecewise-linear
    φ(x) = p0·x + Σ wᵢ max(x − rᵢ, 0); the whole operator is fixed by φ (Masing's rules),
    which is what :func:`pi_inverse_parameters` uses. XT §5.1's baseline: 200 plays with
    weights by RLS (:class:`piezolab.identify.baselines.PIEstimator`).
    """
    r, _ = _thresholds(thresholds)
    w = np.atleast_1d(np.asarray(weights, dtype=np.float64))
    if w.shape != r.shape:
        raise ValueError(f"weights: one weight per threshold is required, got {w.shape} for {r.shape}")
    x = _path(x, "x")
    return linear * x + _play_kernel(x, r, _per_threshold(y0, r.shape[0], "y0")) @ w


def pi_inverse_parameters(thresholds, weights, linear: float = 0.0) -> tuple[np.ndarray, np.ndarray, float]:
    """Thresholds, weights and linear term of the inverse of a PI operator (from rest).

    Sort the thresholds, 0 = r₀ < r₁ < … < r_m, with w₀ = p₀ (the linear term) and let
    Wᵢ = Σ_{j≤i} w_j, the slope of the initial loading curve φ on [rᵢ, rᵢ₊₁]. The inverse
    of a PI operator is the PI operator whose loading curve is φ⁻¹ (Krejčí; Kuhnen 2003):
    φ⁻¹ is piecewise linear with breakpoints r′ᵢ = φ(rᵢ) and slopes 1/Wᵢ, so

    .. math::

        r'_i = \\sum_{j=0}^{i} w_j (r_i - r_j),\\qquad p'_0 = \\frac{1}{W_0},\\qquad
        w'_i = \\frac{1}{W_i} - \\frac{1}{W_{i-1}} = -\\frac{w_i}{W_i W_{i-1}}

    and PI′[PI[x]] = x, PI[PI′[v]] = v for every path from rest. It exists when φ is
    strictly increasing: every Wᵢ > 0 (in particular p₀ > 0 or a weight at r = 0).
    Returns ``(r′₁…r′_m, w′₁…w′_m, p′₀)``.
    """
    r, w = _pi_terms(thresholds, weights, linear)
    slopes = np.cumsum(w)
    if np.any(slopes <= 0.0):
        i = int(np.flatnonzero(slopes <= 0.0)[0])
        raise ValueError(
            f"weights: the PI operator is not invertible: the slope of its loading curve on "
            f"[r={r[i]:g}, next threshold) is {slopes[i]:g}, it must be > 0 everywhere "
            "(cumulative weights including the linear term)"
        )
    r_inv = np.concatenate([[0.0], np.cumsum(np.diff(r) * slopes[:-1])])  # φ(rᵢ)
    w_inv = 1.0 / slopes[1:] - 1.0 / slopes[:-1]
    return r_inv[1:], w_inv, float(1.0 / slopes[0])


def pi_inverse_rest(thresholds, weights, linear: float, rest) -> tuple[np.ndarray, float]:
    """The memory of the inverse's plays (:func:`pi_inverse_parameters`) that matches the forward
    PI operator's memory ``rest`` (its plays' outputs zᵢ, one per threshold) at x = 0, and the
    forward output there, v₀ = Σ wᵢ zᵢ.

    On every path the inverse's plays follow z′ᵢ = Wᵢ zᵢ + Σ_{j>i} w_j z_j (sorted thresholds,
    Wᵢ = Σ_{j≤i} w_j with w₀ = p₀; Kuhnen 2003), so started from that memory the inverse maps
    v₀ to 0 and stays PI⁻¹ of the forward operator started from ``rest``. Returns
    ``(z′₁…z′_m, v₀)`` in the order of :func:`pi_inverse_parameters`' thresholds.
    """
    r_in, _ = _thresholds(thresholds)
    z_in = np.broadcast_to(np.asarray(rest, dtype=np.float64), r_in.shape)
    w_in = np.atleast_1d(np.asarray(weights, dtype=np.float64))
    shift = float(w_in @ z_in)
    r, w = _pi_terms(thresholds, weights, linear)  # sorted, merged, r[0] = 0 carrying p₀
    z = np.zeros(len(r))
    for threshold, memory in zip(r_in, z_in):  # equal thresholds share one memory (ρ·r)
        z[np.searchsorted(r, threshold)] = memory
    slopes = np.cumsum(w)
    tail = np.concatenate([np.cumsum((w * z)[::-1])[::-1][1:], [0.0]])  # Σ_{j>i} w_j z_j
    return (slopes * z + tail)[1:], shift


def pi_inverse(v, thresholds, weights, linear: float = 0.0) -> np.ndarray:
    """x = PI⁻¹[v] for the PI operator (``thresholds``, ``weights``, ``linear``), from rest.

    See :func:`pi_inverse_parameters`; ``pi_operator(pi_inverse(v, …), …) ≈ v`` to rounding.
    """
    r_inv, w_inv, p_inv = pi_inverse_parameters(thresholds, weights, linear)
    return pi_operator(v, r_inv, w_inv, p_inv)


# --------------------------------------------------------------------------- discretised Preisach


@numba.njit(cache=True, inline="always")
def _ramp(z):
    return 0.0 if z <= 0.0 else (1.0 if z >= 1.0 else z)


@numba.njit(cache=True)
def kp_step(levels, width, weights, linear, s, x):
    """One sample of the discretised Preisach operator (:func:`kp_hysterons`): the hysteron
    states ``s`` are updated in place at input ``x``; returns p0·x + Σ μ_c s_c."""
    m = levels.shape[0]
    out = linear * x
    c = 0
    for i in range(m):
        up = _ramp((x - levels[i]) / width)
        for j in range(i + 1):
            dn = _ramp((x - levels[j]) / width)
            v = s[c]
            if up > v:
                v = up
            if dn < v:
                v = dn
            s[c] = v
            out += weights[c] * v
            c += 1
    return out


@numba.njit(cache=True)
def _kp_trial(levels, width, weights, linear, s, x):
    """(output, slope) of :func:`kp_step` at x from the states s, without updating them."""
    m = levels.shape[0]
    out = linear * x
    slope = linear
    c = 0
    for i in range(m):
        zu = (x - levels[i]) / width
        up = _ramp(zu)
        for j in range(i + 1):
            zd = (x - levels[j]) / width
            dn = _ramp(zd)
            v = s[c]
            moving = False
            if up > v:
                v = up
                moving = 0.0 < zu < 1.0
            if dn < v:
                v = dn
                moving = 0.0 < zd < 1.0
            out += weights[c] * v
            if moving:
                slope += weights[c] / width
            c += 1
    return out, slope


@numba.njit(cache=True)
def kp_inverse_step(levels, width, weights, linear, s, target):
    """The input x that makes :func:`kp_step` output ``target`` from the states ``s``; the
    states are then stepped with it (in place) and x returned.

    From fixed states the output is continuous, piecewise linear and increasing in x
    (slope ≥ p0 > 0), so the root is unique: Newton's method on the pieces, kept inside a
    bracket that bisection narrows whenever a Newton step would leave it (tolerance 1e-12
    relative to the bracket).
    """
    total = 0.0
    for c in range(weights.shape[0]):
        total += weights[c]
    # p0·x ≤ F(x) ≤ p0·x + Σμ: the root lies in [(target − Σμ)/p0, target/p0]
    lo = (target - total) / linear
    hi = target / linear
    if lo > hi:
        lo, hi = hi, lo
    x = 0.5 * (lo + hi)
    for _ in range(200):
        f, slope = _kp_trial(levels, width, weights, linear, s, x)
        f -= target
        if f == 0.0:
            break
        if f > 0.0:
            hi = x
        else:
            lo = x
        if hi - lo <= 1e-12 * (abs(lo) + abs(hi) + 1e-300):
            break
        nxt = x - f / slope
        if not (lo < nxt < hi):
            nxt = 0.5 * (lo + hi)
        x = nxt
    kp_step(levels, width, weights, linear, s, x)
    return x


@numba.njit(cache=True)
def _kp_hysterons_kernel(x, levels, width):
    m = levels.shape[0]
    n_h = m * (m + 1) // 2
    out = np.empty((x.shape[0], n_h))
    s = np.zeros(n_h)
    r = np.empty(m)
    for k in range(x.shape[0]):
        for i in range(m):
            r[i] = _ramp((x[k] - levels[i]) / width)
        c = 0
        for i in range(m):
            for j in range(i + 1):
                v = s[c]
                if r[i] > v:
                    v = r[i]
                if r[j] < v:
                    v = r[j]
                s[c] = v
                out[k, c] = v
                c += 1
    return out


@numba.njit(cache=True)
def _kp_output_kernel(x, levels, width, weights, linear):
    s = np.zeros(weights.shape[0])
    out = np.empty(x.shape[0])
    for k in range(x.shape[0]):
        out[k] = kp_step(levels, width, weights, linear, s, x[k])
    return out


@numba.njit(cache=True)
def _kp_inverse_kernel(z, levels, width, weights, linear):
    s = np.zeros(weights.shape[0])
    out = np.empty(z.shape[0])
    for k in range(z.shape[0]):
        out[k] = kp_inverse_step(levels, width, weights, linear, s, z[k])
    return out


def _kp_grid(levels, width) -> tuple[np.ndarray, float]:
    levels = np.ascontiguousarray(np.atleast_1d(levels), dtype=np.float64)
    if levels.ndim != 1 or not len(levels) or not np.all(np.isfinite(levels)) or np.any(np.diff(levels) < 0):
        raise ValueError("levels: a non-empty, finite, non-decreasing 1-D grid is required")
    width = float(width)
    if not (np.isfinite(width) and width > 0.0):
        raise ValueError(f"width: must be finite and > 0, got {width!r}")
    return levels, width


def kp_hysterons(x, levels, width) -> np.ndarray:
    """States of the discretised Preisach operator's hysterons along ``x``, from rest.

    A Preisach operator is a weighted sum of relays; its discretised form here uses
    ramp hysterons (Krasnosel'skii–Pokrovskii kernels) on a grid ``levels`` L₀ ≤ … ≤ L_{M−1}
    with ramp ``width`` Δ, one per pair j ≤ i:

    .. math::

        s_{ij}(k) = \\min\\bigl(\\max(s_{ij}(k-1),\\ ρ_i(x(k))),\\ ρ_j(x(k))\\bigr),\\qquad
        ρ_l(x) = \\mathrm{clip}((x - L_l)/Δ,\\ 0,\\ 1)

    so s_ij rises from 0 to 1 as x climbs from L_i to L_i + Δ and falls back as x descends
    from L_j + Δ to L_j (the relay (α, β) = (L_i + Δ, L_j) with its switch spread over Δ);
    the pairs i = j are reversible ramps. With Δ the grid's spacing the operator's output
    is continuous and piecewise linear in x (a relay grid's is a staircase), and linear in
    the hysterons' weights. Rest: every state 0 (the state reached climbing from below the
    grid). Returns shape (n, M(M+1)/2), pairs in the order (0,0), (1,0), (1,1), (2,0), ….
    """
    levels, width = _kp_grid(levels, width)
    return _kp_hysterons_kernel(_path(x, "x"), levels, width)


def kp_operator(x, levels, width, weights, linear: float) -> np.ndarray:
    """w = p0·x + Σ μ_c s_c[x] (:func:`kp_hysterons`), from rest, without the (n, M(M+1)/2) states."""
    levels, width = _kp_grid(levels, width)
    weights = np.ascontiguousarray(weights, dtype=np.float64)
    if weights.shape != (len(levels) * (len(levels) + 1) // 2,):
        raise ValueError(f"weights: one per hysteron ({len(levels) * (len(levels) + 1) // 2}) is required, "
                         f"got {weights.shape}")
    return _kp_output_kernel(_path(x, "x"), levels, width, weights, float(linear))


def kp_inverse(w, levels, width, weights, linear: float) -> np.ndarray:
    """x = KP⁻¹[w]: the input path whose :func:`kp_operator` output is ``w``, from rest
    (exact per sample to 1e-12; needs ``linear`` > 0 and weights ≥ 0)."""
    levels, width = _kp_grid(levels, width)
    weights = np.ascontiguousarray(weights, dtype=np.float64)
    if not float(linear) > 0.0 or np.any(weights < 0.0):
        raise ValueError("kp_inverse: the operator must be increasing (linear > 0, weights >= 0)")
    return _kp_inverse_kernel(_path(w, "w"), levels, width, weights, float(linear))
