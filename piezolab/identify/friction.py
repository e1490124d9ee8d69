"""What a linear actuator model leaves unexplained, and the Dahl length that describes it, from records.

CC eq. 3 in the identified ratios reads (m/T)ẍ + (c/T)ẋ + (k/T)x = u + H: H (in V) is the
part of the command the linear model does not account for, −F_h/T when the model is the
plant's linear part. :func:`disturbance_from_record` computes it from a record alone (the
measured position and the applied command: a real stage reports no friction force).

:func:`fit_friction_length` chooses the length ℓ of the Dahl operator
(:func:`piezolab.hysteresis.dahl_operator`) that the compound controller's ``"dahl"`` network
input needs, from the same records: the ℓ whose f_D(x; ℓ), with ẋ and a constant beside
it, explains H best in least squares. Nothing of a plant's parameters enters: ℓ is what
the data say, and the fit reports how much of H it explains, since a record without slow
travel and reversals (a broadband multisine keeps the friction in pre-sliding, where its
reversal transients are shorter than the motion) does not show the length at all. The
identification of ``cc2020-compound`` (experiments/) plays a slow 5 Hz sine for it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Sequence

import numpy as np
from scipy.optimize import minimize_scalar
from scipy.signal import savgol_filter

from piezolab.hysteresis import dahl_operator

__all__ = ["FrictionFit", "disturbance_from_record", "fit_friction_length", "smoothing_window"]

UM = 1e6
LENGTH_GRID_UM = (0.02, 100.0)  # the lengths searched: from a bristle's nanometres to half a stroke
MIN_EXPLAINED = 0.5  # below this share of H's variance the records do not show a length
SKIP_S = 0.1  # each record's start (the step from rest, which stiction holds back) is left out


def smoothing_window(fs: float, smoothing_s: float) -> int:
    """Odd Savitzky–Golay window of about ``smoothing_s`` seconds (at least 5 samples)."""
    window = max(5, int(round(smoothing_s * fs)))
    return window if window % 2 else window + 1


def disturbance_from_record(model: dict[str, float], measured, applied, fs: float, *,
                            smoothing_s: float = 0.001) -> np.ndarray:
    """H(k) (V): what the model does not explain, from the record alone (no friction needed).

    CC eq. 3 in the model's ratios reads (m/T)ẍ + (c/T)ẋ + (k/T)x = u + H with H = −F_h/T
    when the model is the plant's linear part, so

        H = (m/T) ẍ + (c/T) ẋ + (k/T) x − u .

    x, ẋ, ẍ come from the measured position (µm → m) and u from the applied command, both
    through the same cubic Savitzky–Golay filter of ``smoothing_s`` (1 ms, 31 samples): the
    sensor's 2 nm of noise, differentiated twice at 30 kHz, would otherwise swamp H (σ ≈
    0.09 V on the m/T ẍ term alone), and filtering u the same way keeps both sides of the
    equation on the same footing (the ZOH command jumps every sample). Checked on
    ``cc-actuator`` with the XT reference (tests/unit/test_control_runner_compound.py): the
    ε of this H is within 10 % of the ε of the plant's true −F_h/T (0.5 ms leaves noise,
    up to +55 %; 2 ms smooths the friction's reversals away, up to +70 %) — except right
    after a jump of x_d (a pass join), where the smoothing cannot follow: ε is taken after
    the first 10 ms of a pass.
    """
    y = np.asarray(measured, dtype=np.float64) / UM
    window = smoothing_window(fs, smoothing_s)
    if len(y) < window:
        raise ValueError(f"record: {len(y)} samples are fewer than the {window}-sample smoothing window")
    x = savgol_filter(y, window, 3)
    v = savgol_filter(y, window, 3, deriv=1) * fs
    a = savgol_filter(y, window, 3, deriv=2) * fs ** 2
    u = savgol_filter(np.asarray(applied, dtype=np.float64), window, 3)
    return model["m_over_T"] * a + model["c_over_T"] * v + model["k_over_T"] * x - u


@dataclass(frozen=True)
class FrictionFit:
    """The Dahl length the records show (``length_um``, None when they show none) and how well."""

    length_um: float | None
    best_length_um: float  # the least-squares optimum, also when it explains too little to be used
    rms_v: float  # RMS of H − (a·f_D + b·ẋ + c) at the best length
    rms_without_v: float  # RMS of H − (b·ẋ + c): the same fit without the operator
    explained: float  # 1 − rms_v² / rms_without_v²: the share of H's variance the operator explains
    coefficients: tuple[float, float, float]  # a (V), b (V·s/µm), c (V) at the best length
    samples: int

    def to_dict(self) -> dict:
        return {"length_um": self.length_um, "best_length_um": self.best_length_um, "rms_v": self.rms_v,
                "rms_without_v": self.rms_without_v, "explained": self.explained,
                "coefficients": list(self.coefficients), "samples": self.samples,
                "min_explained": MIN_EXPLAINED}


def fit_friction_length(model: dict[str, float], records: Sequence[tuple[np.ndarray, np.ndarray]],
                        fs: float) -> FrictionFit:
    """ℓ minimising Σ (H − a·f_D(x; ℓ) − b·ẋ − c)² on each of ``records`` ((applied V, measured µm)
    pairs); the record the operator explains best gives the length.

    H is :func:`disturbance_from_record` of the record under ``model`` (its m/T, c/T, k/T);
    x and ẋ are the measured position smoothed by the same filter (a hysteresis operator
    fed the sensor noise would flip direction on every wiggle). The first ``SKIP_S`` of
    each record is left out. Records are fitted one by one rather than pooled: in a
    broadband record H is mostly what a linear model misses at high frequency, which
    would drown the slow record that shows the friction's transitions. ℓ is searched on a
    log grid over ``LENGTH_GRID_UM`` and refined by a bounded search around the best grid
    point; it is reported as the length only when the operator explains at least
    ``MIN_EXPLAINED`` of H's variance beyond ẋ and a constant.
    """
    fits = [fit for fit in (_fit_one(model, applied, measured, fs) for applied, measured in records)
            if fit is not None]
    if not fits:
        raise ValueError(f"records: none is longer than {SKIP_S:g} s plus the smoothing window")
    best = max(fits, key=lambda fit: fit.explained)
    return replace(best, length_um=best.best_length_um if best.explained >= MIN_EXPLAINED else None)


def _fit_one(model: dict[str, float], applied, measured, fs: float) -> FrictionFit | None:
    window = smoothing_window(fs, 0.001)
    skip = int(round(SKIP_S * fs))
    measured = np.asarray(measured, dtype=np.float64)
    if len(measured) <= skip + window:
        return None
    target = disturbance_from_record(model, measured, applied, fs)[skip:]
    path = savgol_filter(measured, window, 3)
    velocity = (savgol_filter(measured, window, 3, deriv=1) * fs)[skip:]
    ones = np.ones_like(target)

    def residual(length: float) -> tuple[float, np.ndarray]:
        feature = dahl_operator(path, length, x0=float(path[0]))[skip:]
        basis = np.column_stack([feature, velocity, ones])
        coef, *_ = np.linalg.lstsq(basis, target, rcond=None)
        return float(np.sqrt(np.mean((target - basis @ coef) ** 2))), coef

    grid = np.geomspace(*LENGTH_GRID_UM, 41)
    scores = [residual(float(length))[0] for length in grid]
    best = int(np.argmin(scores))
    lo, hi = math.log(grid[max(best - 1, 0)]), math.log(grid[min(best + 1, len(grid) - 1)])
    refined = minimize_scalar(lambda log_length: residual(math.exp(log_length))[0], bounds=(lo, hi),
                              method="bounded", options={"xatol": 1e-3})
    length = math.exp(refined.x) if refined.fun < scores[best] else float(grid[best])
    rms, coef = residual(length)
    plain = np.column_stack([velocity, ones])
    without, *_ = np.linalg.lstsq(plain, target, rcond=None)
    rms_without = float(np.sqrt(np.mean((target - plain @ without) ** 2)))
    explained = 1.0 - (rms / rms_without) ** 2 if rms_without > 0 else 0.0
    return FrictionFit(length, length, rms, rms_without, float(explained), tuple(float(c) for c in coef),
                       int(len(target)))
