"""ARX model with a constant term, simulated in free run from rest.

.. math::

    y(k) = -\\sum_{i=1}^{n_a} a_i\\, y(k-i) + \\sum_{j=0}^{n_b-1} b_{n_k+j}\\, u(k-n_k-j) + c

``b`` holds the full numerator with the delay n_k as leading zeros and ``a = [1, a_1, …]``
(the :class:`~piezolab.models.lti.LTIModel` convention). Free run means the model's own
past outputs are fed back (never the measured ones), from rest: u, y = 0 before sample 0.
By linearity that is ``B/A·u + c/A·1``, computed with two ``lfilter`` calls; plus
``output_offset``, the sensor's reading at rest (a constant on the output, not inside the
recursion, so it holds from sample 0).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
from scipy.signal import lfilter

from piezolab.models.base import envelope, register_model


@register_model("arx")
@dataclass(frozen=True)
class ARXModel:
    b: tuple[float, ...]
    a: tuple[float, ...] = (1.0,)
    offset: float = 0.0
    fitted_on: dict[str, Any] | None = field(default=None, compare=False)
    output_offset: float = 0.0  # µm, the sensor's reading at rest, added to the free run

    def __post_init__(self) -> None:
        if not self.a or self.a[0] != 1.0:
            raise ValueError(f"a: the first denominator coefficient must be 1, got {self.a[:1]}")
        if not self.b:
            raise ValueError("b: at least one numerator coefficient is required")
        if not (all(np.isfinite(self.b)) and all(np.isfinite(self.a)) and np.isfinite(self.offset)
                and np.isfinite(self.output_offset)):
            raise ValueError("b, a, offset, output_offset: coefficients must be finite")

    @property
    def dc_gain(self) -> float:
        """Steady-state dy/du."""
        return float(np.sum(self.b) / np.sum(self.a))

    def simulate(self, u: np.ndarray) -> np.ndarray:
        """Free-run output for the command path ``u`` from rest."""
        u = np.asarray(u, dtype=np.float64)
        a = np.asarray(self.a)
        return (lfilter(np.asarray(self.b), a, u) + lfilter([self.offset], a, np.ones_like(u))
                + self.output_offset)

    def to_json(self) -> dict[str, Any]:
        params = {"b": list(map(float, self.b)), "a": list(map(float, self.a)), "offset": float(self.offset)}
        if self.output_offset:
            params["output_offset"] = float(self.output_offset)
        return envelope("arx", params, self.fitted_on)

    @classmethod
    def _from_params(cls, params: dict[str, Any], fitted_on: dict[str, Any] | None) -> "ARXModel":
        return cls(tuple(params["b"]), tuple(params["a"]), float(params["offset"]), fitted_on,
                   float(params.get("output_offset", 0.0)))
