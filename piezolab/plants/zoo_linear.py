"""The zoo's linear parts: continuous pole sets → exact zero-order-hold state space.

A zoo member's driver (amplifier + electrical dynamics, order 1–3) and flexure (mechanical
2nd order) are stated as continuous-time systems with unit DC gain and discretised
exactly for a zero-order-held input: with the augmented matrix
M = [[A, B], [0, 0]]·Ts, e^M = [[Φ, Γ], [0, 1]] gives x(k+1) = Φ x(k) + Γ u(k),
y(k) = C x(k). ZOH keeps the DC gain exactly (C (I − Φ)⁻¹ Γ = −C A⁻¹ B).

Sections are written in a scaled form (states of the size of the output, rates in units
of ω) so the matrices stay well conditioned at kHz poles:

- real pole at ω:           ẋ = ω (u − x)
- pair at ω, damping ζ:     ẋ1 = ω x2,  ẋ2 = ω (u − x1 − 2ζ x2),  y = x1

A cascade feeds each section's output into the next.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Section:
    """One continuous section: a real pole (``zeta is None``) or a 2nd-order pair, at ``freq_hz``."""

    freq_hz: float
    zeta: float | None = None

    @property
    def order(self) -> int:
        return 1 if self.zeta is None else 2

    def describe(self) -> str:
        if self.zeta is None:
            return f"pole {self.freq_hz / 1000:.2g} kHz"
        return f"pair {self.freq_hz / 1000:.2g} kHz ζ {self.zeta:.2g}"


def cascade(sections: tuple[Section, ...], dc_gain: float = 1.0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Continuous (A, B, C) of ``sections`` in series, DC gain ``dc_gain``."""
    order = sum(s.order for s in sections)
    a = np.zeros((order, order))
    b = np.zeros(order)
    c = np.zeros(order)
    row = 0
    previous_output = None  # index of the previous section's output state
    for section in sections:
        w = 2.0 * math.pi * section.freq_hz
        if section.zeta is None:
            a[row, row] = -w
            inputs = [(row, w)]
            output = row
            row += 1
        else:
            a[row, row + 1] = w
            a[row + 1, row] = -w
            a[row + 1, row + 1] = -2.0 * section.zeta * w
            inputs = [(row + 1, w)]
            output = row
            row += 2
        for index, gain in inputs:
            if previous_output is None:
                b[index] = gain
            else:
                a[index, previous_output] += gain
        previous_output = output
    c[previous_output] = dc_gain
    return a, b, c


def zoh(a: np.ndarray, b: np.ndarray, ts: float) -> tuple[np.ndarray, np.ndarray]:
    """Exact ZOH discretisation (Φ, Γ) of ẋ = A x + B u over one sample ``ts``."""
    from scipy.linalg import expm  # here: importing the plants need not import scipy.linalg

    n = a.shape[0]
    m = np.zeros((n + 1, n + 1))
    m[:n, :n] = a * ts
    m[:n, n] = b * ts
    e = expm(m)
    return e[:n, :n], e[:n, n]


def discrete_cascade(sections: tuple[Section, ...], ts: float, dc_gain: float = 1.0):
    """(Φ, Γ, C) of ``sections`` in series, discretised exactly for a ZOH input."""
    a, b, c = cascade(sections, dc_gain)
    phi, gamma = zoh(a, b, ts)
    return phi, gamma, c


def discrete_dc_gain(phi: np.ndarray, gamma: np.ndarray, c: np.ndarray) -> float:
    """C (I − Φ)⁻¹ Γ."""
    return float(c @ np.linalg.solve(np.eye(phi.shape[0]) - phi, gamma))
