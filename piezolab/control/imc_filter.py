"""The IMC filter F of XT Fig. 4 (eq. 36, as corrected: PAPER-NOTES erratum 6).

.. math::

    F(z^{-1}) = \\left(\\frac{1 - a_F}{1 - a_F z^{-1}}\\right)^n, \\qquad F(1) = 1

The paper prints (1 − a_F)/(1 − a_F z⁻¹)^n, whose static gain (1 − a_F)^{1−n} is not 1
for n > 1: a constant reference would be tracked with a gain error. Kept as
:func:`printed_imc_filter` only so a test can show it.
"""

from __future__ import annotations

import numpy as np


def _check(a_f: float, n: int) -> None:
    if not (0.0 <= a_f < 1.0):
        raise ValueError(f"a_F: must be in [0, 1) for a stable filter, got {a_f!r}")
    if int(n) != n or n < 1:
        raise ValueError(f"n: must be a positive integer, got {n!r}")


def imc_filter(a_f: float, n: int = 1) -> tuple[np.ndarray, np.ndarray]:
    """(b, a) of F = ((1 − a_F)/(1 − a_F z⁻¹))^n, in scipy.signal.lfilter's convention."""
    _check(a_f, n)
    b = np.array([(1.0 - a_f) ** n])
    a = np.array([1.0])
    for _ in range(int(n)):
        a = np.convolve(a, [1.0, -a_f])
    return b, a


def printed_imc_filter(a_f: float, n: int = 1) -> tuple[np.ndarray, np.ndarray]:
    """The form XT eq. 36 prints, (1 − a_F)/(1 − a_F z⁻¹)^n — only to show why it is wrong."""
    _check(a_f, n)
    b, a = imc_filter(a_f, n)
    return np.array([1.0 - a_f]), a


def static_gain(b: np.ndarray, a: np.ndarray) -> float:
    """F(1) = Σb / Σa."""
    return float(np.sum(b) / np.sum(a))
