"""Discrete PID on the tracking error, with output limits and anti-windup.

.. math::

    e(k) = r(k) - y(k), \\qquad
    u(k) = u_0 + K_p e(k) + K_i \\sum_{j \\le k} e(j) + K_d [e(k) - e(k-1)]

Gains are per sample, as XT 5.2 quotes them (Kp 2.2381, Ki 0.3857, Kd 4.2733 for its
trimmed Ziegler–Nichols PID). The command is clipped to [u_min, u_max]; the integral
stops growing while the output is clipped in the direction of the error (conditional
integration), so a saturated start does not wind the integrator up.

The law is stepped by the kernel :func:`piezolab.control._stepping._pid_law` on the
controller's own state arrays (:class:`~piezolab.control._stepping.KernelState`), which
the compiled loops run too: one implementation, wherever the PID runs.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from piezolab.control import _stepping as S
from piezolab.control.base import register_controller


def clamp_with_conditional_integration(u: float, error: float, u_min: float, u_max: float) -> tuple[float, bool]:
    """u clamped to [u_min, u_max], and whether the integrator takes this step's sum.

    Conditional integration (anti-windup): at a limit the integral only moves back from
    it (error < 0 at u_max, error > 0 at u_min); inside the range it always moves (a NaN
    u lands here too: the caller decides). The compound controller's; the PIDs' kernel
    (:func:`piezolab.control._stepping._pid_law`) applies the same rule.
    """
    if u > u_max:
        return u_max, error < 0
    if u < u_min:
        return u_min, error > 0
    return u, True


@register_controller("pid")
@dataclass
class PID:
    kp: float
    ki: float = 0.0
    kd: float = 0.0
    bias: float = 0.0
    u_min: float = 0.0
    u_max: float = 10.0
    _kernel: S.KernelState = field(init=False, repr=False, compare=False)

    NAN_MESSAGE = "pid: the command is NaN"

    def __post_init__(self) -> None:
        for name in ("kp", "ki", "kd", "bias", "u_min", "u_max"):
            value = getattr(self, name)
            if not math.isfinite(value):
                raise ValueError(f"pid.{name}: must be finite, got {value!r}")
        if self.u_min >= self.u_max:
            raise ValueError(f"pid.u_min: must be below u_max={self.u_max}, got {self.u_min}")
        floats, ints = S.empty_slots()
        floats[S.CFG] = np.array([self.kp, self.ki, self.kd, self.bias, self.u_min, self.u_max], dtype=np.float64)
        floats[S.ST] = np.zeros(2)  # [I, e_prev]
        ints[S.I_ST] = np.zeros(S.N_INT_STATE, dtype=np.int64)  # IST_FLAG: no previous error yet
        self._kernel = S.KernelState(S.PID, "pid", self.NAN_MESSAGE, floats, ints)
        self._st, self._ist = self._kernel.float_slot(S.ST), self._kernel.int_slot(S.I_ST)

    @property
    def _integral(self) -> float:
        return float(self._st[0])

    @property
    def _previous_error(self) -> float | None:
        return float(self._st[1]) if self._ist[S.IST_FLAG] else None

    def reset(self) -> None:
        self._kernel.reset()

    def step(self, y: float, r: float) -> float:
        """u(k); a non-finite y or r raises FloatingPointError (the Controller protocol's faults)."""
        return self._kernel.step(y, r)

    def to_json(self) -> dict[str, Any]:
        return {"type": "pid", "kp": self.kp, "ki": self.ki, "kd": self.kd,
                "bias": self.bias, "u_min": self.u_min, "u_max": self.u_max}

    @classmethod
    def from_json(cls, data: dict[str, Any]) -> "PID":
        fields = {key: value for key, value in data.items() if key != "type"}
        unknown = set(fields) - {"kp", "ki", "kd", "bias", "u_min", "u_max"}
        if unknown:
            raise ValueError(f"pid: unknown fields {sorted(unknown)}")
        numbers = {}
        for key, value in fields.items():
            if isinstance(value, bool) or not isinstance(value, int | float):
                raise ValueError(f"pid.{key}: must be a number, got {value!r}")
            numbers[key] = float(value)
        return cls(**numbers)
