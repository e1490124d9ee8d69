"""Inverse-model feedforward plus PID (XT 5.2, after its ref. [9]).

.. math::

    u(k) = G_c[r](k) + K_p e(k) + K_i \\sum_{j \\le k} e(j) + K_d [e(k) - e(k-1)],
    \\qquad e = r - y

G_c = L̂2⁻¹ Ĥ⁻¹ L̂1⁻¹ is the same inverse chain as the IMC's
(:class:`~piezolab.control.imc.InverseChain`), run open loop on the reference: with the
whole ``reference`` it aims at r(k + ``preview_samples``) (default: the model's delay,
so the feedforward alone does not lag); without one, or in :meth:`hold` mode, on the r
passed to :meth:`step`. The PID acts on the current error, gains per sample as
:class:`~piezolab.control.pid.PID`. The sum is clamped to [``u_min``, ``u_max``]; the
integral only moves while unclamped or towards unclamping (conditional integration).
"""

from __future__ import annotations

import math
from typing import Any

from piezolab.control.base import PreviewReference, from_json_checked, register_controller
from piezolab.control.imc import InverseChain, as_sandwich_model
from piezolab.control.pid import pid_update

__all__ = ["FeedforwardPID"]

_FIELDS = ("model", "kp", "ki", "kd", "preview", "reference", "u_min", "u_max")


@register_controller("ff_pid")
class FeedforwardPID(PreviewReference):
    """u = G_c(r) + PID(r − y); ``model`` a :class:`SandwichModel` (or JSON) with Ĥ⁻¹."""

    _preview_name = "ff_pid"
    NAN_MESSAGE = "ff_pid: the inverse model returned NaN"

    def __init__(self, model, *, kp: float, ki: float = 0.0, kd: float = 0.0, preview="delay", reference=None,
                 u_min: float = 0.0, u_max: float = 10.0) -> None:
        self.model = as_sandwich_model(model)
        for name, value in (("kp", kp), ("ki", ki), ("kd", kd), ("u_min", u_min), ("u_max", u_max)):
            if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
                raise ValueError(f"ff_pid.{name}: must be a finite number, got {value!r}")
        if not u_min < u_max:
            raise ValueError(f"ff_pid.u_min: must be below u_max={u_max}, got {u_min}")
        self.kp, self.ki, self.kd = float(kp), float(ki), float(kd)
        self.u_min, self.u_max = float(u_min), float(u_max)
        self._gc = InverseChain(self.model)
        self._set_preview(preview, self._gc.delay, reference)
        self.reset()

    def reset(self) -> None:
        self._gc.reset()
        self._integral = 0.0
        self._previous_error = None
        self._reset_preview()
        self.last_feedforward = 0.0

    def step(self, y: float, r: float) -> float:
        ahead = self._ahead(r)
        u_ff = self._gc.step(ahead)
        u = pid_update(self, r - y, u_ff)
        if u != u:
            raise FloatingPointError(self.NAN_MESSAGE)
        self.last_feedforward = u_ff
        return u

    def to_json(self) -> dict[str, Any]:
        return {"type": "ff_pid", "model": self.model.to_json(), "kp": self.kp, "ki": self.ki, "kd": self.kd,
                "preview": self.preview, "preview_samples": self.preview_samples, "delay": self.delay,
                "reference": None if self.reference is None else self.reference.tolist(),
                "u_min": self.u_min, "u_max": self.u_max}

    @classmethod
    def from_json(cls, data: dict[str, Any]) -> "FeedforwardPID":
        return from_json_checked(cls, data, "ff_pid", _FIELDS, derived=("preview_samples", "delay"))
