"""Error figures of a simulation or a tracking run.

Validation (XT 5.1, Fig. 7): free-run simulation ŷ against the measured y.

.. math::

    e = y - \\hat y, \\quad \\mathrm{RMS} = \\sqrt{\\overline{e^2}}, \\quad
    \\mathrm{NRMSE} = \\frac{\\lVert e \\rVert}{\\lVert y - \\bar y \\rVert}, \\quad
    \\mathrm{fit} = 100\\,(1 - \\mathrm{NRMSE})\\ \\%

Tracking (XT 5.2, Fig. 8): e = r − y from the start of the reference; max and RMS after
the first 10 ms, the settle time into a band, XT's transition time, and the same per pass
of a repeated reference.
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


# --------------------------------------------------------------------------- tracking (XT 5.2)


def settle_time_ms(error: np.ndarray, fs: float, band_um: float) -> float | None:
    """Time from sample 0 after which |error| stays within ±``band_um``, ms.

    0.0 when it never leaves the band; None when the last sample is outside (the band is
    never entered for good within the record).
    """
    outside = np.flatnonzero(np.abs(np.asarray(error, dtype=np.float64)) > band_um)
    if len(outside) == 0:
        return 0.0
    if outside[-1] == len(error) - 1:
        return None
    return float((outside[-1] + 1) / fs * 1e3)


def tracking_metrics(reference: np.ndarray, measured: np.ndarray, fs: float, *, skip_s: float = 0.01,
                     band_um: float = 0.1) -> dict[str, float | None]:
    """XT 5.2's figures of one tracking run from the start of the reference (k = 0).

    ``max_err_um`` and ``rms_err_um``: max and RMS of |r − y| over the samples after the
    first ``skip_s`` (10 ms: the transient of the initial offset is the settle time's
    business); ``settle_ms``: :func:`settle_time_ms` of r − y into ±``band_um`` (XT: "enters
    the ±0.1 µm band after 3 ms"), None if never.
    """
    r = np.asarray(reference, dtype=np.float64)
    y = np.asarray(measured, dtype=np.float64)
    if r.shape != y.shape or r.ndim != 1:
        raise ValueError(f"measured: shape {y.shape} must equal the reference's {r.shape} (1-D)")
    skip = int(round(skip_s * fs))
    if skip >= len(r):
        raise ValueError(f"skip_s: {skip_s} s skips all {len(r)} samples")
    error = r - y
    scored = np.abs(error[skip:])
    return {"max_err_um": float(scored.max()), "rms_err_um": float(np.sqrt(np.mean(scored ** 2))),
            "settle_ms": settle_time_ms(error, fs, band_um)}


def transition_time_ms(reference: np.ndarray, measured: np.ndarray, fs: float, *, band_um: float | None = None,
                       fraction: float = 0.05) -> float | None:
    """XT's "transition time" (过渡时间): the settling time of the initial offset's step.

    The time after which |r − y| stays within ±``band_um``; by default the textbook band,
    ``fraction`` (5 %) of the initial error |r(0) − y(0)| (the 3 µm offset of XT Fig. 8c:
    ±0.15 µm). None when the error never stays within it, also when e(0) is 0 and no band
    is given.
    """
    error = np.asarray(reference, dtype=np.float64) - np.asarray(measured, dtype=np.float64)
    if band_um is None:
        if not 0.0 < fraction < 1.0:
            raise ValueError(f"fraction: must be in (0, 1), got {fraction!r}")
        band_um = fraction * abs(float(error[0]))
        if band_um == 0.0:
            return None
    return settle_time_ms(error, fs, band_um)


def per_pass_metrics(reference_pass: np.ndarray, measured: np.ndarray, fs: float, *, skip_s: float = 0.01,
                     band_um: float = 0.1) -> list[dict[str, float | None]]:
    """:func:`tracking_metrics` of each pass of a reference played repeatedly.

    ``measured`` holds whole passes of ``reference_pass`` end to end (its length a multiple
    of the pass length); each pass is scored on its own, from its first sample.
    """
    r = np.asarray(reference_pass, dtype=np.float64)
    y = np.asarray(measured, dtype=np.float64)
    n = len(r)
    if n == 0 or len(y) % n:
        raise ValueError(f"measured: {len(y)} samples are not whole passes of {n}")
    return [tracking_metrics(r, y[i * n:(i + 1) * n], fs, skip_s=skip_s, band_um=band_um)
            for i in range(len(y) // n)]
