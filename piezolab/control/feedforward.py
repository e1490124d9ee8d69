"""Inverse-model feedforward plus PID (XT 5.2, after its ref. [9]).

.. math::

    u(k) = G_c[r](k) + K_p e(k) + K_i \\sum_{j \\le k} e(j) + K_d [e(k) - e(k-1)],
    \\qquad e = r - y

G_c = L̂2⁻¹ Ĥ⁻¹ L̂1⁻¹ is the same inverse chain as the IMC's
(:class:`~piezolab.control.imc.InverseChain`), run open loop on the reference: with the
whole ``reference`` it aims at r(k + ``preview_samples``) (default: the model's delay,
so the feedforward alone does not lag); without one, or in :meth:`hold` mode, on the r
passed to :meth:`step`; ``dropped_zeros`` as the IMC's (the stored reference shaped by
the adjoint of the zeros the inverses drop, ZPETC). The PID acts on the current error, gains per sample as
:class:`~piezolab.control.pid.PID`. The sum is clamped to [``u_min``, ``u_max``]; the
integral only moves while unclamped or towards unclamping (conditional integration).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from piezolab.control import _stepping as S
from piezolab.control.base import PreviewReference, from_json_checked, register_controller
from piezolab.control.imc import InverseChain, as_sandwich_model, check_dropped_zeros, check_h_inverse

__all__ = ["FeedforwardPID"]

_FIELDS = ("model", "kp", "ki", "kd", "preview", "reference", "dropped_zeros", "h_inverse", "u_min", "u_max")


@register_controller("ff_pid")
class FeedforwardPID(PreviewReference):
    """u = G_c(r) + PID(r − y); ``model`` a :class:`SandwichModel` (or JSON) with Ĥ⁻¹.

    ``dropped_zeros`` and ``h_inverse`` (where G_c's Ĥ⁻¹ comes from) as for the IMC
    (:class:`~piezolab.control.imc.IMCController`, :func:`~piezolab.control.imc.h_inverse_block`).

    Stepped by the kernel :func:`piezolab.control._stepping._ff_pid_step` on the controller's
    own state arrays (G_c's blocks, the PID's memories, the preview), which the compiled
    loops run too.
    """

    _preview_name = "ff_pid"
    NAN_MESSAGE = "ff_pid: the inverse model returned NaN"

    def __init__(self, model, *, kp: float, ki: float = 0.0, kd: float = 0.0, preview="delay", reference=None,
                 dropped_zeros: str = "zpetc", h_inverse: str = "auto", u_min: float = 0.0,
                 u_max: float = 10.0) -> None:
        self.model = as_sandwich_model(model)
        self.dropped_zeros = check_dropped_zeros("ff_pid", dropped_zeros)
        self.h_inverse = check_h_inverse("ff_pid", h_inverse)
        for name, value in (("kp", kp), ("ki", ki), ("kd", kd), ("u_min", u_min), ("u_max", u_max)):
            if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
                raise ValueError(f"ff_pid.{name}: must be a finite number, got {value!r}")
        if not u_min < u_max:
            raise ValueError(f"ff_pid.u_min: must be below u_max={u_max}, got {u_min}")
        self.kp, self.ki, self.kd = float(kp), float(ki), float(kd)
        self.u_min, self.u_max = float(u_min), float(u_max)
        floats, ints = S.empty_slots()
        gc = InverseChain(self.model, self.h_inverse, (self.u_min, self.u_max))
        h_inv_kind = gc.slots(floats, ints)
        self._set_preview(preview, gc.delay, reference)
        floats[S.REF] = (gc.shaped_reference(self.reference, self.dropped_zeros) if self.reference is not None
                         else np.zeros(1))
        floats[S.CFG] = np.array([self.kp, self.ki, self.kd, self.u_min, self.u_max])
        floats[S.ST] = np.zeros(5)  # [I, e_prev, u_ff, s2, s1]
        ints[S.I_CFG] = np.array([self.preview_samples, 0, 0, h_inv_kind], dtype=np.int64)
        tracking, k, has_reference = self._preview_state()
        ints[S.I_ST] = np.array([0, tracking, k, 0, has_reference, S.FAULT_NONE], dtype=np.int64)
        self._kernel = S.KernelState(S.FF_PID, "ff_pid", self.NAN_MESSAGE, floats, ints)
        self._st, self._ist = self._kernel.float_slot(S.ST), self._kernel.int_slot(S.I_ST)

    @property
    def _integral(self) -> float:
        return float(self._st[0])

    @property
    def _previous_error(self) -> float | None:
        return float(self._st[1]) if self._ist[S.IST_FLAG] else None

    @property
    def last_feedforward(self) -> float:
        """G_c's output at the last step (V)."""
        return float(self._st[2])

    def reset(self) -> None:
        """Rest: G_c and the PID at 0; following the reference from its sample 0 (if any)."""
        self._kernel.reset()

    def step(self, y: float, r: float) -> float:
        """u(k); a fault (non-finite y or r, NaN from G_c) raises FloatingPointError (the Controller protocol)."""
        return self._kernel.step(y, r)

    def to_json(self) -> dict[str, Any]:
        return {"type": "ff_pid", "model": self.model.to_json(), "kp": self.kp, "ki": self.ki, "kd": self.kd,
                "preview": self.preview, "preview_samples": self.preview_samples, "delay": self.delay,
                "reference": None if self.reference is None else self.reference.tolist(),
                "dropped_zeros": self.dropped_zeros, "h_inverse": self.h_inverse, "u_min": self.u_min, "u_max": self.u_max}

    @classmethod
    def from_json(cls, data: dict[str, Any]) -> "FeedforwardPID":
        return from_json_checked(cls, data, "ff_pid", _FIELDS, derived=("preview_samples", "delay"))
