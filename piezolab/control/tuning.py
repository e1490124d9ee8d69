"""Ziegler–Nichols PID gains from an identified model (XT 5.2's PID baseline).

1. **Linearisation** (:func:`linearise`): the sandwich L̂2 Ĥ L̂1 with Ĥ replaced by the
   gain that makes the model's static gain equal to its average slope over the whole
   input range — the least-squares slope of ŷ against u along one slow 0 → u_max → 0
   triangle from rest (so the loop's rising and falling branches both count):

   .. math:: G(z) = s\\,\\hat L_2(z)\\hat L_1(z),\\qquad s = K_{avg} / (\\hat L_1(1)\\hat L_2(1))

2. **Ultimate point** (:func:`ultimate_point`): the frequency ω_u where arg G(e^{jω}) = −π;
   a proportional loop u = K e is marginally stable at K_u = 1/|G(e^{jω_u})| and
   oscillates with the period P_u = 2π/ω_u samples.
3. **Rule** (:data:`RULES`): K_p = c_p K_u, T_i = c_i P_u, T_d = c_d P_u (classic:
   0.6, 0.5, 0.125), in :class:`~piezolab.control.pid.PID`'s per-sample form
   K_i = K_p/T_i, K_d = K_p T_d (T in samples). ``trim`` scales all three gains
   (XT's "trimmed" ZN gains).

:func:`closed_loop_poles` checks the loop of the linearisation with the discrete PID.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.optimize import brentq

from piezolab.control.pid import PID
from piezolab.models.lti import LTIModel

__all__ = ["RULES", "ZieglerNichols", "closed_loop_poles", "linearise", "pid_polynomials", "ultimate_point",
           "ziegler_nichols"]

# (c_p, c_i, c_d): K_p = c_p K_u, T_i = c_i P_u, T_d = c_d P_u
RULES = {
    "classic": (0.6, 0.5, 0.125),
    "pessen": (0.7, 0.4, 0.15),
    "some_overshoot": (1.0 / 3.0, 0.5, 1.0 / 3.0),
    "no_overshoot": (0.2, 0.5, 1.0 / 3.0),
}


def linearise(model, *, u_range: tuple[float, float] = (0.0, 10.0), n_samples: int = 3000) -> LTIModel:
    """G = s·L̂2·L̂1 with s from the model's average slope over ``u_range`` (see the module docstring)."""
    lo, hi = float(u_range[0]), float(u_range[1])
    if not hi > lo:
        raise ValueError(f"linearise.u_range: high must exceed low, got {u_range!r}")
    up = np.linspace(lo, hi, n_samples)
    u = np.concatenate([np.linspace(0.0, lo, n_samples // 10, endpoint=False), up, up[::-1]])
    y = model.simulate(u)
    cycle = slice(len(u) - 2 * n_samples, len(u))
    slope = float(np.polyfit(u[cycle], y[cycle], 1)[0])
    b = np.convolve(model.l1.b, model.l2.b)
    a = np.convolve(model.l1.a, model.l2.a)
    s = slope / (model.l1.dc_gain * model.l2.dc_gain)
    return LTIModel(tuple(float(v) for v in b * s), tuple(float(v) for v in a),
                    {"linearised": "average slope over u_range", "u_range": [lo, hi], "gain_um_per_v": slope})


def _response(lti: LTIModel, w: np.ndarray) -> np.ndarray:
    z = np.exp(-1j * np.asarray(w))
    num = np.polyval(np.asarray(lti.b)[::-1], z)
    den = np.polyval(np.asarray(lti.a)[::-1], z)
    return num / den


def ultimate_point(lti: LTIModel) -> tuple[float, float]:
    """(K_u, P_u in samples) of the first −180° phase crossing of ``lti`` on (0, π)."""
    w = np.linspace(1e-4, math.pi - 1e-6, 20000)
    phase = np.unwrap(np.angle(_response(lti, w)))
    below = np.flatnonzero(phase <= -math.pi)
    if not len(below) or below[0] == 0:
        raise ValueError("ultimate_point: the phase never reaches −180° below Nyquist (no ultimate gain)")
    i = below[0]
    # at the crossing G(e^{jω}) is real and negative: refine on Im G, which changes sign there
    w_u = brentq(lambda x: float(_response(lti, np.array([x]))[0].imag), w[i - 1], w[i], xtol=1e-14)
    k_u = 1.0 / float(np.abs(_response(lti, np.array([w_u])))[0])
    return k_u, 2.0 * math.pi / w_u


@dataclass(frozen=True)
class ZieglerNichols:
    """Gains (per sample, :class:`PID`'s form) and how they were obtained."""

    kp: float
    ki: float
    kd: float
    ultimate_gain: float  # V/µm
    ultimate_period_samples: float
    gain_um_per_v: float  # the linearisation's static gain
    rule: str
    trim: float
    linearisation: LTIModel

    def pid(self, **options) -> PID:
        return PID(self.kp, self.ki, self.kd, **options)

    def to_dict(self) -> dict:
        return {"kp": self.kp, "ki": self.ki, "kd": self.kd, "ultimate_gain": self.ultimate_gain,
                "ultimate_period_samples": self.ultimate_period_samples, "gain_um_per_v": self.gain_um_per_v,
                "rule": self.rule, "trim": self.trim}


def ziegler_nichols(model, *, rule: str = "classic", trim: float = 1.0,
                    u_range: tuple[float, float] = (0.0, 10.0)) -> ZieglerNichols:
    """ZN gains for a sandwich ``model`` (or an :class:`LTIModel` taken as the linearisation)."""
    if rule not in RULES:
        raise ValueError(f"ziegler_nichols.rule: must be one of {sorted(RULES)}, got {rule!r}")
    if not (math.isfinite(trim) and trim > 0):
        raise ValueError(f"ziegler_nichols.trim: must be a finite number > 0, got {trim!r}")
    lti = model if isinstance(model, LTIModel) else linearise(model, u_range=u_range)
    k_u, p_u = ultimate_point(lti)
    c_p, c_i, c_d = RULES[rule]
    kp = c_p * k_u
    ki, kd = kp / (c_i * p_u), kp * c_d * p_u
    return ZieglerNichols(trim * kp, trim * ki, trim * kd, k_u, p_u, lti.dc_gain, rule, float(trim), lti)


def pid_polynomials(kp: float, ki: float, kd: float) -> tuple[np.ndarray, np.ndarray]:
    """C(z) = K_p + K_i/(1 − z⁻¹) + K_d(1 − z⁻¹) as (num, den) in z⁻¹."""
    num = np.array([kp + ki + kd, -kp - 2.0 * kd, kd])
    return num, np.array([1.0, -1.0])


def closed_loop_poles(lti: LTIModel, kp: float, ki: float, kd: float) -> np.ndarray:
    """Poles of C·G/(1 + C·G) (roots in z of A·(1 − z⁻¹) + B·C_num)."""
    c_num, c_den = pid_polynomials(kp, ki, kd)
    open_num = np.convolve(lti.b, c_num)
    open_den = np.convolve(lti.a, c_den)
    size = max(len(open_num), len(open_den))
    char = np.zeros(size)
    char[: len(open_den)] += open_den
    char[: len(open_num)] += open_num
    return np.roots(char)
