"""Compound controller of Chen & Chen (CC §3): u = u1 + u2 + u3 at the stage's 30 kHz.

.. math::

    u_1 = \\frac{m\\ddot x_d + c\\dot x_d + k x_d}{T} \\quad\\text{(erratum 2: positive)},\\qquad
    u_2 = -R^{-1}B^TPX,\\qquad u_3 = -\\hat H = -\\hat w^T\\varphi(x_v)

with X = [∫e, e, ė], e = x_d − x, A = [[0,1,0],[0,0,1],[0,−k/m,−c/m]], B = [0,0,−T/m]ᵀ,
P the solution of AᵀP + PA − PBR⁻¹BᵀP + Q = 0 (erratum 1) and the weights adapted by
dŵ/dt = +r·XᵀPB·φ (erratum 3, derived in :mod:`piezolab.control.certificate`).

**Units.** Signals are kept in µm and s; the theorem's quantities (X, A, B, Q, R, P, r,
V) are in µm and the time unit ``time_unit_s``: X = [µm·tu, µm, µm/tu], u in V. Its
default is the model's own time scale (:func:`natural_scales`, below): 0.89 ms on
cc-actuator's identified model, CC's 1 ms on its nominal one. The certificate's radius depends on these units (PAPER-NOTES note 9): the same
gains expressed in SI give a vacuous radius (:func:`piezolab.control.certificate.change_units`).

**LQR weights.** Default Q = diag(10, 1, 0.01), R = 0.1 in the units of X. With CC's
actuator and a 1 ms unit these are the gains K = [10 V/(µm·ms), 4.33 V/µm, 0.51 V/(µm/ms)]
(1e10 V/(m·s), 4.3e6 V/m, 510 V·s/m): continuous closed-loop poles at 528 Hz and 1.95 kHz
(ζ = 0.93), well inside what the 30 kHz loop with its observer tolerates (discrete
spectral radius 0.90, also with the bristles' pre-sliding stiffness added to k). Much
larger derivative gains are not realisable at 30 kHz (K_d·T/m·Ts must stay well below 1).

**Scales from the model** (a change from the paper, :func:`natural_scales`). Kept in
absolute units, CC's weights and its 3 kHz observer set the same gains on every stage; on
one with 6× the input authority and 3× the natural frequency (cc zoo's "fast" member)
K_d·T/m·Ts is 5 and the loop saturated rail to rail (15 µm), on the "stiff" one the RBF
term made it worse (ratio 3.5). So the defaults take CC's design as the dimensionless one it
is: the time unit is ``TIME_UNIT_RADIANS``/ω̂n (CC: 1 ms × √(k/m) = 3162 rad/s of its
actuator) and the observer ``OBSERVER_OVER_NATURAL``·ω̂n (CC: 3 kHz on 503 Hz), capped at
``OBSERVER_MAX_FRACTION`` of fs, with ω̂n = √(k̂/m̂) of the model. The closed loop then sits
at the same multiples of the stage's natural frequency whatever the stage.

**Reference.** Given ``reference`` (one pass, µm) the controller knows the trajectory
in advance and replays it periodically, sample k using pass sample k mod N: u1 uses
x_d and its derivatives at t_k + ``ff_shift``·Ts (half a sample compensates the
zero-order hold) from the cubic through the 4 neighbouring samples of the pass (each
pass on its own: the jump between passes is left to the feedback); ẋ_d is the same
cubic's slope at t_k. ``r`` passed to :meth:`step` gives e (it should be the same
reference). Without ``reference`` the derivatives are causal backward differences of the
r stream (u1 then lags by about a sample).

**ė** comes from a 3-state observer (x, v and a constant input disturbance d in V, which
absorbs the friction so that v̂ is unbiased) on the linear model, driven by the applied
(clamped) command, poles at ``observer_hz`` (default 5.96 ω̂n, CC's 3 kHz) in a Butterworth pattern:
ė = ẋ_d − v̂. e = r − y uses the measurement itself.

**Network inputs** (``inputs``): ``"paper"`` (default) is CC's x_v = [x, f(x)], f the
elementary hysteresis operator of eq. 17 (curve x²); ``"dahl"`` (a change from the paper)
is [x, f_D(x), ẋ] with the exponential operator f_D = s − (s − f_e)·e^(−|x − x_e|/ℓ)
(:func:`piezolab.hysteresis.dahl_operator`, s the direction of motion, ℓ =
``dahl_length_um``): at constant speed LuGre's bristle state is exactly this (h/g, Dahl's
model), so the friction is a smooth, nearly linear function of f_D, which flips from −1
to +1 over the few ℓ after a reversal where the paper's f(x_e) ± (x − x_e)² hardly
moves; ẋ separates the Stribeck and viscous parts. ℓ has no default: it is a property of
the stage's friction, so it comes from data — a ``second_order`` model's
``friction_length_um``, which the identification fits on its records
(:func:`piezolab.identify.friction.fit_friction_length`), or the user. With a reference
both inputs are evaluated on x_d(k + ``lead``), ẋ_d(k + ``lead``) (noise-free: a
hysteresis operator fed the 2 nm-noisy measurement flips direction on every noise wiggle
at low speed; the lead, 3 samples, aligns the update with the error it corrects),
otherwise on the observer's x̂, v̂. Basis: normalised Gaussians (eq. 18) on a grid of
``centers`` per input (default ``DEFAULT_CENTERS``) over ``input_ranges`` (default: the
reference's range, the operator's range along three passes of it, ±max|ẋ_d|), common
width ``width`` grid spacings; the weights are integrated with the sample time Ts (Euler).

**Model.** ``k_over_T``, ``c_over_T``, ``m_over_T`` have no defaults: they are the stage's
(an identified ``second_order`` model's, :func:`services.control.runner.compound_linear_part`).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from scipy.linalg import solve_continuous_are
from scipy.signal import cont2discrete, place_poles

from piezolab.control.base import check_inputs, register_controller
from piezolab.control.pid import clamp_with_conditional_integration
from piezolab.hysteresis import dahl_increment

__all__ = ["CompoundController", "DahlOperator", "ElementaryOperator", "lqr_matrices", "natural_scales"]

FS = 30000.0
UM = 1e6
# Gaussians per network input: 3 along x (the friction hardly depends on the position), 7 along
# the hysteresis operator (and ẋ) where the friction changes.
DEFAULT_CENTERS = {"paper": (3, 7), "dahl": (3, 7, 7)}
# CC's design in its actuator's own time scale (PLANT.md: √(k/m) = √(1e6/0.1) = 3162 rad/s):
TIME_UNIT_RADIANS = 1e-3 * math.sqrt(1.0e6 / 0.1)  # its 1 ms unit, in radians of the natural oscillation
OBSERVER_OVER_NATURAL = 2 * math.pi * 3000.0 / math.sqrt(1.0e6 / 0.1)  # its 3 kHz observer over ω_n
OBSERVER_MAX_FRACTION = 0.3  # of fs: the discrete observer poles stay clear of the sample rate
_FIELDS = ("k_over_T", "c_over_T", "m_over_T", "q", "r_weight", "time_unit_s", "reference", "ff_shift",
           "observer_hz", "rbf", "inputs", "centers", "width", "adapt_gain", "adapt_sign", "dahl_length_um",
           "input_ranges", "lead", "initial_weights", "feedback", "u_min", "u_max", "fs")


def lqr_matrices(k_over_T: float, c_over_T: float, m_over_T: float,
                 time_unit_s: float = 1e-3) -> tuple[np.ndarray, np.ndarray]:
    """CC eq. 10's A and B in µm and ``time_unit_s`` (B per V)."""
    tu = time_unit_s
    A = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0],
                  [0.0, -k_over_T / m_over_T * tu * tu, -c_over_T / m_over_T * tu]])
    B = np.array([[0.0], [0.0], [-UM / m_over_T * tu * tu]])
    return A, B


def natural_scales(k_over_T: float, m_over_T: float, fs: float = FS) -> dict[str, float]:
    """The default ``time_unit_s`` and ``observer_hz`` of a model with ω̂n = √(k̂/m̂) (module docstring)."""
    wn = math.sqrt(k_over_T / m_over_T)
    return {"time_unit_s": TIME_UNIT_RADIANS / wn,
            "observer_hz": min(OBSERVER_OVER_NATURAL * wn / (2 * math.pi), OBSERVER_MAX_FRACTION * fs)}


class ElementaryOperator:
    """Stateful scalar form of :func:`piezolab.hysteresis.elementary_hysteresis` (CC eq. 17)."""

    __slots__ = ("prev", "f", "x_e", "f_e", "direction")

    def __init__(self, x0: float = 0.0, f0: float = 0.0) -> None:
        self.prev, self.f, self.x_e, self.f_e, self.direction = x0, f0, x0, f0, 0.0

    def __call__(self, x: float) -> float:
        step = x - self.prev
        if step != 0.0:
            s = 1.0 if step > 0.0 else -1.0
            if s != self.direction:
                self.x_e, self.f_e, self.direction = self.prev, self.f, s
            d = x - self.x_e
            self.f = self.f_e + s * d * d
        self.prev = x
        return self.f


class DahlOperator:
    """Stateful scalar form of :func:`piezolab.hysteresis.dahl_operator` (same step, ``dahl_increment``)."""

    __slots__ = ("prev", "f", "decay")

    def __init__(self, length: float, x0: float = 0.0, f0: float = 0.0) -> None:
        self.prev, self.f, self.decay = x0, f0, 1.0 / length

    def __call__(self, x: float) -> float:
        self.f = dahl_increment(self.f, x - self.prev, self.decay)
        self.prev = x
        return self.f


def _cubic_weights(tau: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Weights on r[k−1..k+2] of the interpolating cubic's value, slope, curvature at k + τ (per sample)."""
    nodes = np.array([-1.0, 0.0, 1.0, 2.0])
    out = []
    for j in range(4):
        others = np.delete(nodes, j)
        poly = np.poly1d(others, r=True) / np.prod(nodes[j] - others)
        out.append((poly(tau), poly.deriv(1)(tau), poly.deriv(2)(tau)))
    w = np.array(out)
    return w[:, 0], w[:, 1], w[:, 2]


def _pad_pass(r: np.ndarray) -> np.ndarray:
    """The pass with two samples of cubic extrapolation on each side."""
    head = [4 * r[0] - 6 * r[1] + 4 * r[2] - r[3]]
    head.insert(0, 4 * head[0] - 6 * r[0] + 4 * r[1] - r[2])
    tail = [4 * r[-1] - 6 * r[-2] + 4 * r[-3] - r[-4]]
    tail.append(4 * tail[0] - 6 * r[-1] + 4 * r[-2] - r[-3])
    return np.concatenate([head, r, tail])


@register_controller("compound")
class CompoundController:
    """CC's feedforward + LQR + adaptive RBF controller; see the module docstring.

    Model: ``k_over_T``, ``c_over_T``, ``m_over_T`` (SI, e.g. from
    :class:`piezolab.identify.continuous.SecondOrderActuator`). LQR: ``q`` (diagonal of Q)
    and ``r_weight`` (R) in the units of X. Network: ``rbf`` (False switches u3 off),
    ``adapt_gain`` (r), ``adapt_sign`` (+1 implemented; −1 is eq. 23 as printed, kept
    to show that it diverges). The weights start at ``initial_weights`` (0 when None).
    The command is clamped to [``u_min``, ``u_max``]; while clamped, the integral of e
    only moves in the direction that unclamps and the weights are frozen (anti-windup).
    """

    def __init__(self, *, k_over_T: float, c_over_T: float, m_over_T: float,
                 q=(10.0, 1.0, 0.01), r_weight: float = 0.1, time_unit_s: float | None = None, reference=None,
                 ff_shift: float = 0.5, observer_hz: float | None = None, rbf: bool = True, inputs: str = "paper",
                 centers=None, width: float = 1.0, adapt_gain: float = 20.0, adapt_sign: int = 1,
                 dahl_length_um: float | None = None, input_ranges=None, lead: int = 3, initial_weights=None,
                 feedback: bool = True, u_min: float = 0.0, u_max: float = 10.0, fs: float = FS) -> None:
        if inputs not in ("paper", "dahl"):
            raise ValueError(f"compound.inputs: must be 'paper' or 'dahl', got {inputs!r}")
        if inputs == "dahl" and dahl_length_um is None:
            raise ValueError("compound.dahl_length_um: the 'dahl' input needs the Dahl length (µm) of the stage's "
                             "friction: give it, or a second_order model whose identification found one "
                             "(friction_length_um, from a record with slow travel and reversals)")
        model = [("k_over_T", k_over_T), ("c_over_T", c_over_T), ("m_over_T", m_over_T), ("fs", fs)]
        for name, value in model:
            if not (isinstance(value, int | float) and math.isfinite(value) and value > 0):
                raise ValueError(f"compound.{name}: must be a finite number > 0, got {value!r}")
        scales = natural_scales(k_over_T, m_over_T, fs)  # the defaults: the model's own time scale
        time_unit_s = scales["time_unit_s"] if time_unit_s is None else time_unit_s
        observer_hz = scales["observer_hz"] if observer_hz is None else observer_hz
        positive = [("r_weight", r_weight), ("time_unit_s", time_unit_s), ("observer_hz", observer_hz),
                    ("width", width)]
        if inputs == "dahl":
            positive.append(("dahl_length_um", dahl_length_um))
        for name, value in positive:
            if not (isinstance(value, int | float) and math.isfinite(value) and value > 0):
                raise ValueError(f"compound.{name}: must be a finite number > 0, got {value!r}")
        for name, value in (("ff_shift", ff_shift), ("adapt_gain", adapt_gain), ("u_min", u_min), ("u_max", u_max)):
            if not (isinstance(value, int | float) and math.isfinite(value)):
                raise ValueError(f"compound.{name}: must be a finite number, got {value!r}")
        if not u_min < u_max:
            raise ValueError(f"compound.u_min: must be below u_max={u_max}, got {u_min}")
        if adapt_sign not in (1, -1):
            raise ValueError(f"compound.adapt_sign: must be +1 or -1, got {adapt_sign!r}")
        q = tuple(float(v) for v in q)
        if len(q) != 3 or not all(math.isfinite(v) and v >= 0 for v in q):
            raise ValueError(f"compound.q: three finite weights >= 0 are required, got {q!r}")
        n_inputs = 2 if inputs == "paper" else 3
        centers = DEFAULT_CENTERS[inputs] if centers is None else tuple(int(c) for c in centers)
        if len(centers) != n_inputs or min(centers) < 1:
            raise ValueError(f"compound.centers: {n_inputs} counts >= 1 are required for inputs={inputs!r}, "
                             f"got {centers!r}")
        if int(lead) != lead or lead < 0:
            raise ValueError(f"compound.lead: must be an integer >= 0, got {lead!r}")
        self.k_over_T, self.c_over_T, self.m_over_T = float(k_over_T), float(c_over_T), float(m_over_T)
        self.q, self.r_weight, self.time_unit_s = q, float(r_weight), float(time_unit_s)
        self.ff_shift, self.observer_hz, self.fs = float(ff_shift), float(observer_hz), float(fs)
        self.rbf, self.inputs, self.centers, self.width = bool(rbf), inputs, centers, float(width)
        self.adapt_gain, self.adapt_sign = float(adapt_gain), int(adapt_sign)
        self.dahl_length_um = None if dahl_length_um is None else float(dahl_length_um)
        self.lead, self.u_min, self.u_max = int(lead), float(u_min), float(u_max)
        self.feedback = bool(feedback)
        self.reference = None if reference is None else np.array(reference, dtype=np.float64)
        if self.reference is not None and (self.reference.ndim != 1 or len(self.reference) < 8
                                           or not np.all(np.isfinite(self.reference))):
            raise ValueError("compound.reference: a finite 1-D pass of at least 8 samples (µm) is required")
        self._design()
        self.input_ranges = self._default_ranges() if input_ranges is None else \
            tuple((float(lo), float(hi)) for lo, hi in input_ranges)
        if len(self.input_ranges) != n_inputs or not all(hi > lo for lo, hi in self.input_ranges):
            raise ValueError(f"compound.input_ranges: {n_inputs} (low, high) pairs with high > low are required")
        self.n_weights = int(np.prod(centers))
        if initial_weights is None:
            self.initial_weights = None
        else:
            w0 = np.array(initial_weights, dtype=np.float64)
            if w0.shape != (self.n_weights,) or not np.all(np.isfinite(w0)):
                raise ValueError(f"compound.initial_weights: {self.n_weights} finite values are required")
            self.initial_weights = w0
        self._lo = np.array([lo for lo, _ in self.input_ranges])
        self._scale = np.array([(n - 1) / (hi - lo) for n, (lo, hi) in zip(centers, self.input_ranges)])
        self._top = np.array(centers, dtype=np.float64) - 1.0
        self._dim = np.repeat(np.arange(len(centers)), centers)
        self._grid = np.concatenate([np.arange(n, dtype=np.float64) for n in centers])
        bounds = np.cumsum((0,) + centers)
        self._slices = [slice(a, b) for a, b in zip(bounds[:-1], bounds[1:])]
        self._neg_half_inv_w2 = -0.5 / self.width ** 2
        self.reset()

    # ------------------------------------------------------------------ design

    def _design(self) -> None:
        tu, ts = self.time_unit_s, 1.0 / self.fs
        self.A, self.B = lqr_matrices(self.k_over_T, self.c_over_T, self.m_over_T, tu)
        self.Q, self.R = np.diag(self.q), np.array([[self.r_weight]])
        self.P = solve_continuous_are(self.A, self.B, self.Q, self.R)
        self.K = (self.B.T @ self.P / self.r_weight).ravel()  # u2 = −K·X
        self.PB = (self.P @ self.B).ravel()
        self._ts, self._ts_tu = ts, ts / tu
        # observer on [x (µm), v (µm/s), d (V)]
        wn2, two_zw, gain = self.k_over_T / self.m_over_T, self.c_over_T / self.m_over_T, UM / self.m_over_T
        a_o = np.array([[0.0, 1.0, 0.0], [-wn2, -two_zw, -gain], [0.0, 0.0, 0.0]])
        b_o = np.array([[0.0], [gain], [0.0]])
        phi, gam, _, _, _ = cont2discrete((a_o, b_o, np.array([[1.0, 0.0, 0.0]]), np.zeros((1, 1))), ts, "zoh")
        w = 2 * math.pi * self.observer_hz
        poles = np.exp(ts * w * np.array([-1.0, complex(-0.5, 0.866), complex(-0.5, -0.866)]))
        predictor = place_poles(phi.T, np.array([[1.0], [0.0], [0.0]]), poles).gain_matrix.ravel()
        self._phi, self._gam = phi.tolist(), gam.ravel().tolist()  # Python floats: cheap per step
        self._obs_gain = np.linalg.solve(phi, predictor).tolist()  # current-estimator gain L, Φ L = predictor gain
        self._k_gain, self._pb = self.K.tolist(), self.PB.tolist()
        if self.reference is not None:
            padded = _pad_pass(self.reference)
            n = len(self.reference)
            windows = np.stack([padded[1 + j : 1 + j + n] for j in range(4)], axis=1)  # r[k−1..k+2]
            val, d1, d2 = _cubic_weights(self.ff_shift)
            x_ff, v_ff, a_ff = windows @ val, windows @ d1 * self.fs, windows @ d2 * self.fs ** 2
            self._u1_table = (self.m_over_T * a_ff + self.c_over_T * v_ff + self.k_over_T * x_ff) / UM
            self._vd_table = windows @ _cubic_weights(0.0)[1] * self.fs
            ahead = np.minimum(np.arange(n) + self.lead, n - 1)  # preview within the pass
            self._net_x, self._net_v = self.reference[ahead], self._vd_table[ahead]

    def _default_ranges(self) -> tuple[tuple[float, float], ...]:
        if self.reference is not None:
            lo, hi = float(self.reference.min()), float(self.reference.max())
            vmax = float(np.max(np.abs(self._vd_table)))
        else:
            lo, hi, vmax = 0.0, 50.0, 2.0e4
        if self.inputs == "dahl":
            return ((lo, hi), (-1.0, 1.0), (-vmax, vmax))
        path = np.tile(self.reference, 3) if self.reference is not None else np.array([lo, hi, lo])
        eho = ElementaryOperator()
        f = np.array([eho(float(x)) for x in path])
        return ((lo, hi), (float(f.min()), float(f.max())))

    # ------------------------------------------------------------------ running

    def reset(self) -> None:
        self._k = 0
        self._integral = 0.0  # ∫e dt, µm·s
        self._xhat, self._vhat, self._dhat = 0.0, 0.0, 0.0
        self._r1 = self._r2 = None
        self.weights = np.zeros(self.n_weights) if self.initial_weights is None else self.initial_weights.copy()
        self._op = DahlOperator(self.dahl_length_um) if self.inputs == "dahl" else ElementaryOperator()
        self.last = {}

    def features(self, values) -> np.ndarray:
        """Normalised Gaussian basis φ (eq. 18) at the network inputs ``values``.

        Input j is mapped to grid coordinates z_j ∈ [0, n_j − 1] (clipped: outside the
        ranges the basis is flat); φ_i ∝ exp(−‖z − c_i‖²/(2 width²)) over the grid points
        c_i, which factorises into one Gaussian vector per input.
        """
        z = np.minimum(np.maximum((np.asarray(values, dtype=np.float64) - self._lo) * self._scale, 0.0), self._top)
        g = np.exp(self._neg_half_inv_w2 * (z[self._dim] - self._grid) ** 2)
        slices = self._slices
        phi = g[slices[0]]
        for part in slices[1:]:
            phi = np.multiply.outer(phi, g[part]).ravel()
        return phi / phi.sum()

    def _network_inputs(self) -> tuple[float, ...]:
        """x_v at the current sample (before :meth:`step` advances it)."""
        if self.reference is not None:
            i = self._k % len(self.reference)
            x, v = float(self._net_x[i]), float(self._net_v[i])
        else:
            x, v = self._xhat, self._vhat
        f = self._op(x)
        return (x, f) if self.inputs == "paper" else (x, f, v)

    NAN_MESSAGE = "compound: the command is NaN"

    def step(self, y: float, r: float) -> float:
        y, r = float(y), float(r)
        check_inputs("compound", y, r)
        # observer correction with y(k)
        innovation = y - self._xhat
        gain = self._obs_gain
        self._xhat += gain[0] * innovation
        self._vhat += gain[1] * innovation
        self._dhat += gain[2] * innovation
        # reference terms
        if self.reference is not None:
            i = self._k % len(self.reference)
            u1, vd = float(self._u1_table[i]), float(self._vd_table[i])
        else:
            r1 = r if self._r1 is None else self._r1
            r2 = r1 if self._r2 is None else self._r2
            vd, ad = (r - r1) * self.fs, (r - 2 * r1 + r2) * self.fs ** 2
            u1 = (self.m_over_T * ad + self.c_over_T * vd + self.k_over_T * r) / UM
            self._r1, self._r2 = r, r1
        e = r - y
        integral = self._integral + e * self._ts
        tu = self.time_unit_s
        x1, x2, x3 = integral / tu, e, (vd - self._vhat) * tu
        kk = self._k_gain
        u2 = -(kk[0] * x1 + kk[1] * x2 + kk[2] * x3) if self.feedback else 0.0
        if self.rbf:
            phi = self.features(self._network_inputs())
            u3 = -float(self.weights @ phi)
        else:
            phi, u3 = None, 0.0
        u = u1 + u2 + u3
        if u != u:  # only by overflow, the inputs being finite: before the integral and the weights take it
            raise FloatingPointError(self.NAN_MESSAGE)
        clamped = u > self.u_max or u < self.u_min
        u, integrate = clamp_with_conditional_integration(u, e, self.u_min, self.u_max)
        if integrate:
            self._integral = integral
        if phi is not None and not clamped:
            pb = self._pb
            s = x1 * pb[0] + x2 * pb[1] + x3 * pb[2]  # XᵀPB
            self.weights += (self.adapt_sign * self.adapt_gain * self._ts_tu * s) * phi
        self.last = {"u1": u1, "u2": u2, "u3": u3, "X": (x1, x2, x3), "vd": vd, "phi": phi, "clamped": clamped}
        # observer prediction with the applied command
        xh, vh, dh = self._xhat, self._vhat, self._dhat
        ph, gm = self._phi, self._gam
        (p00, p01, p02), (p10, p11, p12), (p20, p21, p22) = ph
        self._xhat = p00 * xh + p01 * vh + p02 * dh + gm[0] * u
        self._vhat = p10 * xh + p11 * vh + p12 * dh + gm[1] * u
        self._dhat = p20 * xh + p21 * vh + p22 * dh + gm[2] * u
        self._k += 1
        return u

    # ------------------------------------------------------------------ JSON

    def settings(self) -> dict[str, Any]:
        out = {}
        for name in _FIELDS:
            value = getattr(self, name)
            if isinstance(value, np.ndarray):
                value = value.tolist()
            elif isinstance(value, tuple):
                value = [list(v) if isinstance(v, tuple) else v for v in value]
            out[name] = value
        return out

    def to_json(self) -> dict[str, Any]:
        return {"type": "compound", **self.settings()}

    @classmethod
    def from_json(cls, data: dict[str, Any]) -> "CompoundController":
        fields = {key: value for key, value in data.items() if key != "type"}
        unknown = set(fields) - set(_FIELDS)
        if unknown:
            raise ValueError(f"compound: unknown fields {sorted(unknown)}")
        return cls(**fields)

    def with_learned_weights(self) -> "CompoundController":
        """A new controller (from rest) that starts from the weights learned so far."""
        return type(self)(**{**self.settings(), "initial_weights": self.weights.tolist()})
