"""``cc-actuator``: LuGre-friction micro actuator after Chen & Chen (PLANT.md).

    m ẍ + c ẋ + k x + F_h = T u
    F_h = σ0 h + σ1 ḣ + σ2 ẋ,   ḣ = ẋ − |ẋ| h / g(ẋ)
    σ0 g(v) = Fc + (Fs − Fc) e^(−(v/vs)²)

SI inside (x, h in m), reported in µm. Fixed-step RK4, ``substeps`` per 30 kHz sample,
zero-order hold on the applied u; same DAC, sensor noise and ADC as ``xt-stage``.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from . import _kernels as K
from .base import FS, NOISE_STD_UM, Plant


@dataclass(frozen=True)
class LuGreParameters:
    """PLANT.md's table (SI)."""

    m: float = 0.1  # kg
    c: float = 63.0  # N·s/m
    k: float = 1.0e6  # N/m
    T: float = 5.0  # N/V
    sigma0: float = 1.0e6  # N/m
    sigma1: float = 100.0  # N·s/m
    sigma2: float = 10.0  # N·s/m
    Fc: float = 2.0  # N
    Fs: float = 3.0  # N
    vs: float = 1e-3  # m/s


CC_PARAMETERS = LuGreParameters()


class CCActuator(Plant):
    """Single-axis LuGre actuator ``cc-actuator`` (PLANT.md); see :class:`~piezolab.plants.base.Plant`.

    ``substeps``: RK4 steps per sample (PLANT.md: 10). ``friction_free=True`` drops F_h
    (σ0 = σ1 = σ2 = 0), leaving the linear m-c-k plant with static gain T/k = 5 µm/V.
    Internal signals: ``velocity_um_s`` (ẋ, µm/s), ``bristle_h`` (h, µm), ``friction_n``
    (F_h, N).
    """

    name = "cc-actuator"
    axes = ("x",)
    internal_signals = ("velocity_um_s", "bristle_h", "friction_n")
    _meas_index = K.CC_MEAS

    def __init__(self, seed: int = 0, *, substeps: int = 10, friction_free: bool = False) -> None:
        if int(substeps) != substeps or substeps < 1:
            raise ValueError(f"substeps must be a positive integer, got {substeps!r}")
        self.substeps = int(substeps)
        self.friction_free = bool(friction_free)
        p = CC_PARAMETERS
        params = np.zeros((1, K.CC_N_PARAMS))
        params[0, [K.CC_M, K.CC_C, K.CC_K, K.CC_T]] = p.m, p.c, p.k, p.T
        if not self.friction_free:
            params[0, [K.CC_SIGMA0, K.CC_SIGMA1, K.CC_SIGMA2]] = p.sigma0, p.sigma1, p.sigma2
        params[0, [K.CC_FC, K.CC_FS, K.CC_VS]] = p.Fc, p.Fs, p.vs
        params[0, K.CC_SUBSTEPS] = self.substeps
        params[0, K.CC_FRICTION] = 0.0 if self.friction_free else 1.0
        params[0, K.CC_NOISE] = NOISE_STD_UM
        params[0, K.CC_TS] = 1.0 / FS
        self._params = params
        self._kernel = K.cc_run
        self._state = np.zeros((1, K.CC_N_STATE))
        super().__init__(seed)

    @property
    def parameters(self) -> dict[str, float]:
        """The model's constants as used (σ0 = σ1 = σ2 = 0 when friction-free)."""
        values = asdict(CC_PARAMETERS)
        if self.friction_free:
            values.update(sigma0=0.0, sigma1=0.0, sigma2=0.0)
        return values

    def _rest_state(self) -> None:
        self._state[:] = 0.0

    def _initial_measurement(self, draws: np.ndarray) -> None:
        self._state[0, K.CC_MEAS] = K.sense_at_rest(float(draws[0]), self._params[0, K.CC_NOISE])

    def true_state(self) -> dict[str, dict[str, float]]:
        """Noise-free state at the current instant: position x (µm), velocity (µm/s), h (µm)."""
        s = self._state[0]
        return {"x": {"position": float(s[K.CC_X] * 1e6), "velocity_um_s": float(s[K.CC_V] * 1e6),
                      "bristle_h": float(s[K.CC_H] * 1e6)}}

    def __repr__(self) -> str:
        return f"CCActuator(seed={self.seed}, substeps={self.substeps}, friction_free={self.friction_free})"
