"""``xt-stage``: two-axis piezo stage after Xie & Tan, the project's default plant (PLANT.md).

Per axis a sandwich u → L1 → H → L2 → y at 30 kHz:

    L1: w1(k) = 0.6 w1(k−1) + 0.084 w1(k−2) + 0.245 u(k−1)
    H : dh = α d dw1 − β |dw1| h − γ dw1 |h|,   w2 = d w1 − h   (rate-independent Bouc–Wen)
    L2: y(k) = c1 y(k−1) + c2 y(k−2) + w2(k−1) + e2 w2(k−2)

H is integrated exactly along each increment Δw1 (closed form, split where h crosses 0;
:func:`piezolab.plants._kernels.bouc_wen_step`), so h depends on the path of w1 only,
never on how densely it is sampled. u(k) reaches y first at k+2.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from . import _kernels as K
from .base import NOISE_STD_UM, Plant


@dataclass(frozen=True)
class SandwichAxis:
    """Coefficients of one axis (PLANT.md's table)."""

    d: float
    alpha: float
    beta: float
    gamma: float
    c1: float  # L2: y(k−1)
    c2: float  # L2: y(k−2)
    e2: float  # L2: w2(k−2); the w2(k−1) coefficient is 1
    a1: float = 0.6  # L1: w1(k−1)
    a2: float = 0.084  # L1: w1(k−2)
    b1: float = 0.245  # L1: u(k−1)
    e1: float = 1.0


XT_AXES = {
    "x": SandwichAxis(d=4.359, alpha=0.30, beta=0.50, gamma=0.20, c1=0.69, c2=-0.22, e2=-0.17),
    "y": SandwichAxis(d=4.087, alpha=0.28, beta=0.45, gamma=0.20, c1=0.72, c2=-0.25, e2=-0.15),
}


def rate_independent_bouc_wen(
    w1, d: float, alpha: float, beta: float, gamma: float, h0: float = 0.0
) -> np.ndarray:
    """h of PLANT.md's rate-independent Bouc–Wen model along the sampled path ``w1``.

    ``h[0] = h0`` at ``w1[0]``; each increment w1[i−1] → w1[i] is integrated exactly.
    """
    w1 = np.ascontiguousarray(w1, dtype=np.float64)
    return K.bouc_wen_path(w1, float(h0), alpha * d, float(beta), float(gamma))


class XTStage(Plant):
    """Two-axis sandwich stage ``xt-stage`` (PLANT.md); see :class:`~piezolab.plants.base.Plant`.

    ``coupling`` c adds c·y of the other axis to each axis's sensor (``<axis>.measured``);
    ``<axis>.position`` stays the axis's own displacement. Internal signals: ``w1``
    (L1 output), ``w2`` (H output), ``h`` (Bouc–Wen state).
    """

    name = "xt-stage"
    axes = ("x", "y")
    internal_signals = ("w1", "w2", "h")
    _meas_index = K.XT_MEAS

    def __init__(self, seed: int = 0, *, coupling: float = 0.0) -> None:
        coupling = float(coupling)
        if not np.isfinite(coupling):
            raise ValueError(f"coupling must be finite, got {coupling!r}")
        self.coupling = coupling
        params = np.zeros((len(self.axes), K.XT_N_PARAMS))
        for j, axis in enumerate(self.axes):
            a = XT_AXES[axis]
            params[j, [K.XT_A1, K.XT_A2, K.XT_B1]] = a.a1, a.a2, a.b1
            params[j, [K.XT_D, K.XT_ALPHA, K.XT_BETA, K.XT_GAMMA]] = a.d, a.alpha, a.beta, a.gamma
            params[j, [K.XT_C1, K.XT_C2, K.XT_E1, K.XT_E2]] = a.c1, a.c2, a.e1, a.e2
            params[j, K.XT_COUPLING] = coupling
            params[j, K.XT_NOISE] = NOISE_STD_UM
        self._params = params
        self._kernel = K.xt_run
        self._state = np.zeros((len(self.axes), K.XT_N_STATE))
        super().__init__(seed)

    def _rest_state(self) -> None:
        self._state[:] = 0.0

    def _initial_measurement(self, draws: np.ndarray) -> None:
        for j in range(len(self.axes)):
            self._state[j, K.XT_MEAS] = K.sense_at_rest(float(draws[j]), self._params[j, K.XT_NOISE])

    def true_state(self) -> dict[str, dict[str, float]]:
        """Noise-free state at the current instant, per axis: position (y, µm), w1, w2, h."""
        names = {"position": K.XT_Y, "w1": K.XT_W1, "w2": K.XT_W2, "h": K.XT_H}
        return {
            axis: {name: float(self._state[j, index]) for name, index in names.items()}
            for j, axis in enumerate(self.axes)
        }

    def __repr__(self) -> str:
        return f"XTStage(seed={self.seed}, coupling={self.coupling})"
