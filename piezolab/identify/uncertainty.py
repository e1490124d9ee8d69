"""What an identification run knows of its own uncertainty: the records' noise, the model's error.

A controller designed on a model needs both (the IMC filter chosen on the model,
:mod:`piezolab.control.imc_tuning`), and only the identification run has the records:
:func:`uncertainty` is computed there and travels in the model's ``fitted_on``, so a
control service that receives the model alone can use it.
"""

from __future__ import annotations

from typing import Any

import numpy as np

__all__ = ["measurement_noise_um", "relative_error", "uncertainty"]


def measurement_noise_um(y: np.ndarray) -> float:
    """σ of a record's white measurement noise, from its second differences (robust: MAD).

    The second difference of white noise of σ has variance 6σ²; a record sampled at 30 kHz
    changes smoothly between its few jumps (an M-sequence's switches), which the median
    ignores. Meant for the degenerated record (a slow ramp and an M-sequence).
    """
    d2 = np.diff(np.asarray(y, dtype=np.float64), 2)
    if len(d2) < 16:
        raise ValueError(f"y: at least 18 samples are needed to estimate the noise, got {len(d2) + 2}")
    return float(1.4826 * np.median(np.abs(d2 - np.median(d2))) / np.sqrt(6.0))


def relative_error(model, u: np.ndarray, y: np.ndarray) -> float:
    """RMS of y − ŷ(u) over the standard deviation of y: a model's error on a record (held out)
    as a share of what the record moves — the gain uncertainty a design on the model assumes."""
    y = np.asarray(y, dtype=np.float64)
    residual = y - model.simulate(np.asarray(u, dtype=np.float64))
    return float(np.sqrt(np.mean(residual ** 2)) / np.std(y))


def uncertainty(model, noise_record, heldout=None) -> dict[str, Any]:
    """``{"noise_um", "noise_record", "heldout_relative_error", "heldout_record"}`` of a model fitted
    on records whose noise ``noise_record`` (a :class:`~piezolab.datasets.Dataset`, the degenerated one
    where there is one) shows; the relative error is None without a held-out record."""
    return {"noise_um": measurement_noise_um(noise_record.y), "noise_record": noise_record.name,
            "heldout_relative_error": None if heldout is None else relative_error(model, heldout.u, heldout.y),
            "heldout_record": None if heldout is None else heldout.name}
