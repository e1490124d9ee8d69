"""Continuous 2nd-order actuator model (CC eq. 3 without the friction F_h), sampled with a ZOH.

.. math::

    m\\ddot x + c\\dot x + k x = T u \\quad\\Longleftrightarrow\\quad
    G(s) = \\frac{X(s)}{U(s)} = \\frac{1}{(m/T)s^2 + (c/T)s + k/T}

Only the ratios are identifiable from (u, x), so the model holds ``k_over_T`` (V/m),
``c_over_T`` (V·s/m), ``m_over_T`` (V·s²/m), all SI, and the sample rate ``fs`` its
``simulate`` steps at (u in V held over each sample, y in µm, from rest). The compound
controller (:mod:`piezolab.control.compound`) takes its linear part from these three
ratios; :class:`piezolab.identify.continuous.SecondOrderActuator` fits them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from scipy.signal import cont2discrete, lfilter

from piezolab.models.base import envelope, register_model

UM = 1e6  # µm per m


def zoh_coefficients(k_over_t: float, c_over_t: float, m_over_t: float, fs: float) -> tuple[np.ndarray, np.ndarray]:
    """(b, a) of the ZOH discretisation of 1/((m/T)s² + (c/T)s + k/T), output in µm per V."""
    num = [UM / m_over_t]
    den = [1.0, c_over_t / m_over_t, k_over_t / m_over_t]
    b, a, _ = cont2discrete((num, den), 1.0 / fs, method="zoh")
    return np.ravel(b), np.ravel(a)


@register_model("second_order")
@dataclass(frozen=True)
class SecondOrderModel:
    k_over_T: float
    c_over_T: float
    m_over_T: float
    fs: float = 30000.0
    fitted_on: dict[str, Any] | None = field(default=None, compare=False)
    # The Dahl length (µm) the identification records showed (piezolab.identify.friction), or None.
    friction_length_um: float | None = None

    def __post_init__(self) -> None:
        for name in ("k_over_T", "c_over_T", "m_over_T", "fs"):
            value = getattr(self, name)
            if not (isinstance(value, int | float) and not isinstance(value, bool) and math.isfinite(value)
                    and value > 0):
                raise ValueError(f"second_order.{name}: must be a finite number > 0, got {value!r}")
        length = self.friction_length_um
        if length is not None and not (isinstance(length, int | float) and not isinstance(length, bool)
                                       and math.isfinite(length) and length > 0):
            raise ValueError(f"second_order.friction_length_um: must be a finite number > 0 or null, got {length!r}")

    @property
    def static_gain_um_per_v(self) -> float:
        """T/k in µm/V."""
        return UM / self.k_over_T

    @property
    def natural_frequency_hz(self) -> float:
        return math.sqrt(self.k_over_T / self.m_over_T) / (2 * math.pi)

    @property
    def damping_ratio(self) -> float:
        return self.c_over_T / (2.0 * math.sqrt(self.k_over_T * self.m_over_T))

    def controller_settings(self) -> dict[str, float]:
        """The compound controller's linear-model fields (``k_over_T``, ``c_over_T``, ``m_over_T``)."""
        return {"k_over_T": float(self.k_over_T), "c_over_T": float(self.c_over_T), "m_over_T": float(self.m_over_T)}

    def simulate(self, u: np.ndarray) -> np.ndarray:
        """Free-run output (µm) for the command path ``u`` (V) from rest."""
        b, a = zoh_coefficients(self.k_over_T, self.c_over_T, self.m_over_T, self.fs)
        return lfilter(b, a, np.asarray(u, dtype=np.float64))

    def to_json(self) -> dict[str, Any]:
        params = {**self.controller_settings(), "fs": float(self.fs)}
        if self.friction_length_um is not None:
            params["friction_length_um"] = float(self.friction_length_um)
        return envelope("second_order", params, self.fitted_on)

    @classmethod
    def _from_params(cls, params: dict[str, Any], fitted_on: dict[str, Any] | None) -> "SecondOrderModel":
        try:
            length = params.get("friction_length_um")
            return cls(float(params["k_over_T"]), float(params["c_over_T"]), float(params["m_over_T"]),
                       float(params["fs"]), fitted_on, None if length is None else float(length))
        except KeyError as missing:
            raise ValueError(f"model.params.{missing.args[0]}: required for a second_order model") from None
