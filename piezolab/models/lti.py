"""Discrete linear time-invariant blocks (the L1 and L2 of the sandwich, ARX models).

.. math::

    y(k) = \\sum_{j=0}^{n_b} b_j\\, u(k-j) - \\sum_{i=1}^{n_a} a_i\\, y(k-i)

with ``a = [1, a_1, …]`` and ``b = [b_0, b_1, …]`` (leading zeros in ``b`` are the delay
q + 1 of XT eq. 1–3). XT's stage case: L1 ``b = [0, b11]``, ``a = [1, a11, a12]``;
L2 ``b = [0, b21, b22]``, ``a = [1, a21, a22]``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
from scipy.signal import lfilter

from piezolab.models.base import envelope, register_model


@register_model("lti")
@dataclass(frozen=True)
class LTIModel:
    b: tuple[float, ...]
    a: tuple[float, ...] = (1.0,)
    fitted_on: dict[str, Any] | None = field(default=None, compare=False)

    def __post_init__(self) -> None:
        if not self.a or self.a[0] != 1.0:
            raise ValueError(f"a: the first denominator coefficient must be 1, got {self.a[:1]}")
        if not all(np.isfinite(self.b)) or not all(np.isfinite(self.a)):
            raise ValueError("b, a: coefficients must be finite")

    @property
    def delay(self) -> int:
        """Samples before the input first shows at the output (leading zeros of b)."""
        nonzero = np.flatnonzero(np.asarray(self.b))
        return int(nonzero[0]) if len(nonzero) else len(self.b)

    @property
    def dc_gain(self) -> float:
        return float(np.sum(self.b) / np.sum(self.a))

    def simulate(self, u: np.ndarray) -> np.ndarray:
        return lfilter(np.asarray(self.b), np.asarray(self.a), np.asarray(u, dtype=np.float64))

    def to_json(self) -> dict[str, Any]:
        return envelope("lti", {"b": list(map(float, self.b)), "a": list(map(float, self.a))}, self.fitted_on)

    @classmethod
    def _from_params(cls, params: dict[str, Any], fitted_on: dict[str, Any] | None) -> "LTIModel":
        return cls(tuple(params["b"]), tuple(params["a"]), fitted_on)
