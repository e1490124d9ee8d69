"""The cc zoo: LuGre-friction actuators beside ``cc-actuator``, with other numbers.

Same physics and the same kernel as :mod:`piezolab.plants.cc_actuator`
(:func:`piezolab.plants._kernels.cc_run`: m ẍ + c ẋ + k x + F_h = T u, LuGre F_h, RK4 with
``substeps`` per 30 kHz sample, 2 nm sensor noise, 16-bit ADC over 0–60 µm); only the
constants differ. Reusing the plant kernel is the plant side sharing plant code (the
models never see it). Because the kernel is ``cc_run``, the compiled loops treat a cc-zoo
member exactly like ``cc-actuator``.

Every set keeps the quasi-static stroke T·10 V/k (minus what friction holds back) within
25–35 µm, so the 0–60 µm sensor holds the overshoot of a 0 → 10 V step, the resonance
√(k/m)/2π within 200 Hz–2 kHz, and RK4 at 10 substeps well inside its stability region
(tests/unit/test_plant_zoo_cc.py checks both on 0↔10 V steps); the damping (ζ ≥ 0.12) keeps
the validation signal's 3-sample pulses from ringing below 0. Like ``cc-actuator``
(which rings to ~81 µm and −31 µm on 0↔10 V steps), a 10 → 0 V step rings below 0, where
the fixed 0–60 µm ADC clips the reading: the position itself is not clipped.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np

from . import _kernels as K
from .base import FS, NOISE_STD_UM, Plant


@dataclass(frozen=True)
class LuGreSet:
    """One actuator's constants (SI), as in :class:`~piezolab.plants.cc_actuator.LuGreParameters`."""

    m: float  # kg
    c: float  # N·s/m
    k: float  # N/m
    T: float  # N/V
    sigma0: float  # N/m
    sigma1: float  # N·s/m
    sigma2: float  # N·s/m
    Fc: float  # N
    Fs: float  # N
    vs: float  # m/s

    @property
    def resonance_hz(self) -> float:
        return math.sqrt(self.k / self.m) / (2 * math.pi)

    @property
    def zeta(self) -> float:
        return self.c / (2 * math.sqrt(self.k * self.m))

    @property
    def static_gain_um_per_v(self) -> float:
        return 1e6 * self.T / self.k

    def describe(self) -> str:
        return (f"LuGre actuator m {self.m:g} kg, k {self.k:.3g} N/m (f0 {self.resonance_hz:.0f} Hz, "
                f"ζ {self.zeta:.2f}), T {self.T:g} N/V ({self.static_gain_um_per_v:.1f} µm/V), "
                f"σ0 {self.sigma0:.3g} N/m, σ1 {self.sigma1:g} N·s/m, σ2 {self.sigma2:g} N·s/m, "
                f"Fc {self.Fc:g} N, Fs {self.Fs:g} N, vs {self.vs * 1e3:g} mm/s · noise 2 nm")


CC_ZOO_SETS: dict[str, LuGreSet] = {
    # stiff and light: 1 kHz, strong bristles, high Stribeck peak
    "cc-zoo-stiff": LuGreSet(m=0.05, c=158.0, k=2.0e6, T=7.0, sigma0=2.0e6, sigma1=150.0, sigma2=5.0,
                             Fc=3.0, Fs=4.5, vs=2e-3),
    # heavy and soft: 250 Hz, ζ 0.2, weak friction with a slow Stribeck curve
    "cc-zoo-soft": LuGreSet(m=0.2, c=126.5, k=5.0e5, T=1.5, sigma0=5.0e5, sigma1=60.0, sigma2=15.0,
                            Fc=1.0, Fs=1.8, vs=5e-4),
    # fast: 1.6 kHz, stiff bristles, large Coulomb friction
    "cc-zoo-fast": LuGreSet(m=0.02, c=120.0, k=2.0e6, T=6.0, sigma0=3.0e6, sigma1=200.0, sigma2=8.0,
                            Fc=4.0, Fs=5.0, vs=3e-3),
    # sticky: 620 Hz, ζ 0.12, Fs/Fc 2.3 (strong stick-slip), soft bristles
    "cc-zoo-sticky": LuGreSet(m=0.1, c=93.0, k=1.5e6, T=4.0, sigma0=8.0e5, sigma1=40.0, sigma2=20.0,
                              Fc=1.5, Fs=3.5, vs=1e-3),
}


class CCZooActuator(Plant):
    """A single-axis LuGre actuator of the cc zoo; subclasses set :attr:`name`.

    Internal signals as ``cc-actuator``: ``velocity_um_s``, ``bristle_h`` (µm), ``friction_n``.
    The sensor reads the position directly (no gain, no offset).
    """

    axes = ("x",)
    internal_signals = ("velocity_um_s", "bristle_h", "friction_n")
    _meas_index = K.CC_MEAS

    def __init__(self, seed: int = 0, *, substeps: int = 10) -> None:
        if int(substeps) != substeps or substeps < 1:
            raise ValueError(f"substeps must be a positive integer, got {substeps!r}")
        self.substeps = int(substeps)
        p = CC_ZOO_SETS[self.name]
        # rated stroke: 90 % of the quasi-static T·10 V/k (friction holds a little back)
        self.output_range = (0.0, float(math.floor(0.9 * 10 * p.static_gain_um_per_v)))
        params = np.zeros((1, K.CC_N_PARAMS))
        params[0, [K.CC_M, K.CC_C, K.CC_K, K.CC_T]] = p.m, p.c, p.k, p.T
        params[0, [K.CC_SIGMA0, K.CC_SIGMA1, K.CC_SIGMA2]] = p.sigma0, p.sigma1, p.sigma2
        params[0, [K.CC_FC, K.CC_FS, K.CC_VS]] = p.Fc, p.Fs, p.vs
        params[0, K.CC_SUBSTEPS] = self.substeps
        params[0, K.CC_FRICTION] = 1.0
        params[0, K.CC_NOISE] = NOISE_STD_UM
        params[0, K.CC_TS] = 1.0 / FS
        self._params = params
        self._kernel = K.cc_run
        self._state = np.zeros((1, K.CC_N_STATE))
        super().__init__(seed)

    @classmethod
    def describe(cls) -> str:
        """One line: the actuator's constants."""
        return CC_ZOO_SETS[cls.name].describe()

    @property
    def parameters(self) -> dict[str, float]:
        """The model's constants (SI)."""
        return asdict(CC_ZOO_SETS[self.name])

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
        return f"{type(self).__name__}(seed={self.seed}, substeps={self.substeps})"


CC_ZOO_PLANTS: dict[str, type[CCZooActuator]] = {
    name: type("".join(p.capitalize() for p in name.split("-")), (CCZooActuator,),
               {"name": name, "__module__": __name__})
    for name in CC_ZOO_SETS
}


def cc_zoo_members() -> tuple[str, ...]:
    """Names of the cc zoo's LuGre actuators."""
    return tuple(CC_ZOO_PLANTS)
