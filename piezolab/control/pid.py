"""Discrete PID on the tracking error, with output limits and anti-windup.

.. math::

    e(k) = r(k) - y(k), \\qquad
    u(k) = u_0 + K_p e(k) + K_i \\sum_{j \\le k} e(j) + K_d [e(k) - e(k-1)]

Gains are per sample, as XT 5.2 quotes them (Kp 2.2381, Ki 0.3857, Kd 4.2733 for its
trimmed Ziegler–Nichols PID). The command is clipped to [u_min, u_max]; the integral
stops growing while the output is clipped in the direction of the error (conditional
integration), so a saturated start does not wind the integrator up.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

from piezolab.control.base import register_controller


def clamp_with_conditional_integration(u: float, error: float, u_min: float, u_max: float) -> tuple[float, bool]:
    """u clamped to [u_min, u_max], and whether the integrator takes this step's sum.

    Conditional integration (anti-windup): at a limit the integral only moves back from
    it (error < 0 at u_max, error > 0 at u_min); inside the range it always moves (a NaN
    u lands here too: the caller decides). Shared by the PIDs and the compound controller.
    """
    if u > u_max:
        return u_max, error < 0
    if u < u_min:
        return u_min, error > 0
    return u, True


def pid_update(state, error: float, offset: float) -> float:
    """One step of the module docstring's law with ``u_0 = offset``, clamped to
    [``state.u_min``, ``state.u_max``] with conditional integration; returns u (a NaN passes).

    ``state`` has ``kp``, ``ki``, ``kd``, ``u_min``, ``u_max`` and the memories ``_integral``
    and ``_previous_error``, updated here: the PID and the feedforward-PID share this law.
    """
    derivative = 0.0 if state._previous_error is None else error - state._previous_error
    state._previous_error = error
    integral = state._integral + error
    u = offset + state.kp * error + state.ki * integral + state.kd * derivative
    u, integrate = clamp_with_conditional_integration(u, error, state.u_min, state.u_max)
    if integrate and u == u:  # a NaN leaves the integral as it was (the caller faults)
        state._integral = integral
    return u


@register_controller("pid")
@dataclass
class PID:
    kp: float
    ki: float = 0.0
    kd: float = 0.0
    bias: float = 0.0
    u_min: float = 0.0
    u_max: float = 10.0
    _integral: float = field(default=0.0, init=False, repr=False)
    _previous_error: float | None = field(default=None, init=False, repr=False)

    def __post_init__(self) -> None:
        for name in ("kp", "ki", "kd", "bias", "u_min", "u_max"):
            value = getattr(self, name)
            if not math.isfinite(value):
                raise ValueError(f"pid.{name}: must be finite, got {value!r}")
        if self.u_min >= self.u_max:
            raise ValueError(f"pid.u_min: must be below u_max={self.u_max}, got {self.u_min}")

    def reset(self) -> None:
        self._integral = 0.0
        self._previous_error = None

    def step(self, y: float, r: float) -> float:
        return pid_update(self, r - y, self.bias)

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
