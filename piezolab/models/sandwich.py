"""The identified sandwich u → L̂1 → Ĥ → L̂2 → y (XT eq. 1–3, Fig. 2).

.. math:: \\hat y = \\hat L_2\\bigl(\\hat H[\\hat L_1(u)]\\bigr)

simulated in free run from rest, plus a constant sensor offset c (what the sensor reads
at rest: a real stage's rarely reads 0). Normalisation (XT §3.3 key terms): L̂2's first nonzero
numerator coefficient b21 is 1 and, for the families that can express it exactly,
Ĥ's initial branch has slope 1 at the origin; so ŵ1 = L̂1(u) and ŵ2 = Ĥ[ŵ1] are the
plant's w1, w2 up to the gains those two conventions fix.

The JSON form nests the parts' own envelopes (``l1``, ``h``, ``l2`` and, when the model
carries one, ``h_inverse`` for the controller Gc = L̂2⁻¹ Ĥ⁻¹ L̂1⁻¹ of XT eq. 29).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

import piezolab.models.hysteresis_models  # noqa: F401  (registers the Ĥ types model_from_json rebuilds)
from piezolab.models.base import Model, envelope, model_from_json, register_model
from piezolab.models.lti import LTIModel


@register_model("sandwich")
@dataclass(frozen=True)
class SandwichModel:
    l1: LTIModel
    h: Any  # a hysteresis model of piezolab.models.hysteresis_models
    l2: LTIModel
    h_inverse: Any | None = None
    fitted_on: dict[str, Any] | None = field(default=None, compare=False)
    offset: float = 0.0  # µm, the sensor's reading at rest: ŷ = L̂2(Ĥ[L̂1(u)]) + c

    def __post_init__(self) -> None:
        for name in ("l1", "l2"):
            if not isinstance(getattr(self, name), LTIModel):
                raise TypeError(f"SandwichModel.{name}: an LTIModel is required, got {type(getattr(self, name)).__name__}")
        if not np.isfinite(self.offset):
            raise ValueError(f"SandwichModel.offset: must be finite, got {self.offset!r}")
        if not isinstance(self.h, Model):
            raise TypeError(f"SandwichModel.h: a model with simulate/to_json is required, got {type(self.h).__name__}")

    def intermediate(self, u) -> tuple[np.ndarray, np.ndarray]:
        """(ŵ1, ŵ2) along the command path u."""
        w1 = self.l1.simulate(np.asarray(u, dtype=np.float64))
        return w1, self.h.simulate(w1)

    def simulate(self, u) -> np.ndarray:
        return self.l2.simulate(self.intermediate(u)[1]) + self.offset

    def with_parts(self, **parts) -> "SandwichModel":
        values = {"l1": self.l1, "h": self.h, "l2": self.l2, "h_inverse": self.h_inverse,
                  "fitted_on": self.fitted_on, "offset": self.offset}
        values.update(parts)
        return SandwichModel(**values)

    def to_json(self) -> dict[str, Any]:
        params = {"l1": self.l1.to_json(), "h": self.h.to_json(), "l2": self.l2.to_json()}
        if self.h_inverse is not None:
            params["h_inverse"] = self.h_inverse.to_json()
        if self.offset:
            params["offset"] = float(self.offset)
        return envelope("sandwich", params, self.fitted_on)

    @classmethod
    def _from_params(cls, params: dict[str, Any], fitted_on: dict[str, Any] | None) -> "SandwichModel":
        inverse = params.get("h_inverse")
        return cls(model_from_json(params["l1"]), model_from_json(params["h"]), model_from_json(params["l2"]),
                   None if inverse is None else model_from_json(inverse), fitted_on,
                   float(params.get("offset", 0.0)))
