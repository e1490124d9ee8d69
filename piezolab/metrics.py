"""Error figures of a simulation or a tracking run.

Validation (XT 5.1, Fig. 7): free-run simulation ŷ against the measured y.

.. math::

    e = y - \\hat y, \\quad \\mathrm{RMS} = \\sqrt{\\overline{e^2}}, \\quad
    \\mathrm{NRMSE} = \\frac{\\lVert e \\rVert}{\\lVert y - \\bar y \\rVert}, \\quad
    \\mathrm{fit} = 100\\,(1 - \\mathrm{NRMSE})\\ \\%
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np


@dataclass(frozen=True)
class ValidationMetrics:
    max_err_um: float
    rms_err_um: float
    nrmse: float
    fit_pct: float
    n_samples: int

    def to_dict(self) -> dict[str, float]:
        return asdict(self)


def validation_metrics(measured: np.ndarray, simulated: np.ndarray, *, skip: int = 0) -> ValidationMetrics:
    """Max |e|, RMS e, NRMSE and fit % of ``simulated`` against ``measured`` after ``skip`` samples."""
    y = np.asarray(measured, dtype=np.float64)[skip:]
    y_hat = np.asarray(simulated, dtype=np.float64)[skip:]
    if y.shape != y_hat.shape:
        raise ValueError(f"simulated: shape {y_hat.shape} differs from measured {y.shape}")
    if not np.all(np.isfinite(y_hat)):
        return ValidationMetrics(float("inf"), float("inf"), float("inf"), float("-inf"), len(y))
    error = y - y_hat
    spread = np.linalg.norm(y - y.mean())
    nrmse = float(np.linalg.norm(error) / spread) if spread > 0 else float("inf")
    return ValidationMetrics(float(np.max(np.abs(error))), float(np.sqrt(np.mean(error**2))), nrmse,
                             100.0 * (1.0 - nrmse), len(y))


def residuals(measured: np.ndarray, simulated: np.ndarray) -> np.ndarray:
    """The residual series y − ŷ, for plots."""
    return np.asarray(measured, dtype=np.float64) - np.asarray(simulated, dtype=np.float64)
