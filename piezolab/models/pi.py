"""Prandtl–Ishlinskii model: a static, rate-independent hysteresis from u (V) to y (µm).

.. math::

    y(k) = b + \\sum_{i=1}^{m} w_i\\, F_{r_i}[u](k)

with F_r the play operator (:func:`piezolab.hysteresis.play`) started at rest (F = 0
before sample 0). A weight on r = 0 is the linear term. XT §5.1's comparison model
(200 plays, weights by RLS; :class:`piezolab.identify.baselines.PIEstimator`).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from piezolab.hysteresis import pi_inverse, pi_operator
from piezolab.models.base import envelope, register_model


@register_model("pi")
@dataclass(frozen=True)
class PIModel:
    thresholds: tuple[float, ...]
    weights: tuple[float, ...]
    bias: float = 0.0
    fitted_on: dict[str, Any] | None = field(default=None, compare=False)

    def __post_init__(self) -> None:
        r, w = np.asarray(self.thresholds, dtype=float), np.asarray(self.weights, dtype=float)
        if r.ndim != 1 or r.shape != w.shape or r.size == 0:
            raise ValueError(
                f"thresholds, weights: equal-length, non-empty lists are required, "
                f"got {r.size} thresholds and {w.size} weights"
            )
        if not (np.all(np.isfinite(r)) and np.all(np.isfinite(w)) and np.isfinite(self.bias)):
            raise ValueError("thresholds, weights, bias: must be finite")
        if np.any(r < 0.0):
            raise ValueError(f"thresholds: must be >= 0, got {float(r.min())!r}")

    def simulate(self, u: np.ndarray) -> np.ndarray:
        """y for the command path ``u`` from rest (free run: the model has no output feedback)."""
        return self.bias + pi_operator(np.asarray(u, dtype=np.float64), self.thresholds, self.weights)

    def invert(self, y: np.ndarray) -> np.ndarray:
        """The command u with ``simulate(u) == y`` (analytic PI inverse, from rest).

        u = PI⁻¹[y − b] (:func:`piezolab.hysteresis.pi_inverse`); raises ``ValueError``
        when the loading curve is not strictly increasing (fitted weights can make it so).
        """
        return pi_inverse(np.asarray(y, dtype=np.float64) - self.bias, self.thresholds, self.weights)

    def to_json(self) -> dict[str, Any]:
        params = {
            "thresholds": list(map(float, self.thresholds)),
            "weights": list(map(float, self.weights)),
            "bias": float(self.bias),
        }
        return envelope("pi", params, self.fitted_on)

    @classmethod
    def _from_params(cls, params: dict[str, Any], fitted_on: dict[str, Any] | None) -> "PIModel":
        return cls(tuple(params["thresholds"]), tuple(params["weights"]), float(params["bias"]), fitted_on)
