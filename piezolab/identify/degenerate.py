"""The degenerated sandwich of identification step 1 and its key-term-separated form.

On the degenerated record (XT eq. 5–6) H stays on its initial rising branch ζ0, so the
sandwich is smooth (XT eq. 4, 7–9)::

    L1: w1(k) = Σ_{j=1..n1b} b1j u(k−q1−j) − Σ_{i=1..n1a} a1i w1(k−i)
    p : w2(k) = w1(k) + c1 w1²(k) + … + c_{p−1} w1^p(k)
    L2: y(k)  = w2(k−q2−1) + Σ_{j=2..n2b} b2j w2(k−q2−j) − Σ_{i=1..n2a} a2i y(k−i)

Key terms (XT §3.3): the first-order term of p and b21 are normalised to 1, which fixes
the two gains a sandwich cannot tell apart (L1's gain passes through p's linear term,
p's output scale through L2's). Substituting w2(k−q2−1) and then w1(k−q2−1) into L2
gives one equation linear in θ (eq. 10, 15, 16), written in increments Δx(k) = x(k) − x(k−1):

    Δy(k) = hᵀ(k) θ,
    h(k) = (Δu(k−q−1 … k−q−n1b), −Δw1(k−q2−2 … k−q2−n1a−1), Δw2(k−q2−2 … k−q2−n2b),
            −Δy(k−1 … k−n2a), Δ[w1²](k−q2−1), …, Δ[w1^p](k−q2−1)),   q = q1 + q2 + 1
    θ    = (b11 … b1n1b, a11 … a1n1a, b22 … b2n2b, a21 … a2n2a, c1 … c_{p−1})

Readings of the printed equations (PAPER-NOTES style):

* eq. 8 prints ``Δw1^i(k)``. As the increment of p[w1(k)] (eq. 4) it must be
  Δ[w1^i](k) = w1(k)^i − w1(k−1)^i, the increment of the power; the power of the
  increment (Δw1(k))^i would make w2 depend on how fast w1 moves, not on where it is,
  which a static branch ζ0 does not do. Implemented: the increment of the power. (On
  ``xt-stage``'s noise-free positions with the true w1, w2, the best equation error is
  1.3e−5 µm RMS in this reading, 4.3e−4 µm with the power of the increment.)
* eq. 15's last group prints the delay q1 (``Δw1^i(k−q1−1)``), eq. 10 prints q2; the
  substitution above gives q2. eq. 10 prints ``Δu(k−q1−j)`` and defines q = q1 + q2 + 1
  without using it; the substitution gives eq. 15's Δu(k−q−j). With the stage's
  q1 = q2 = 0 all the printed delays agree.

The record must start at rest (all past u, w1, w2, y zero, PLANT.md): the increments
before sample 0 are zero, and levels are the cumulative sums of the increments.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.signal import lfilter

from piezolab.models.lti import LTIModel


@dataclass(frozen=True)
class SandwichOrders:
    """Orders and delays of the degenerated sandwich (XT eq. 1–3, 8); stage default."""

    n1a: int = 2
    n1b: int = 1
    n2a: int = 2
    n2b: int = 2
    q1: int = 0
    q2: int = 0
    poly_order: int = 5

    @property
    def q(self) -> int:
        return self.q1 + self.q2 + 1

    @property
    def sizes(self) -> tuple[int, int, int, int, int]:
        """Lengths of the groups (b1, a1, b2 from j = 2, a2, c) of θ (eq. 16)."""
        return self.n1b, self.n1a, self.n2b - 1, self.n2a, self.poly_order - 1

    @property
    def n_params(self) -> int:
        return sum(self.sizes)

    def names(self) -> list[str]:
        """Symbol of each entry of θ, in eq. 16's order."""
        return ([f"b1{j}" for j in range(1, self.n1b + 1)] + [f"a1{i}" for i in range(1, self.n1a + 1)]
                + [f"b2{j}" for j in range(2, self.n2b + 1)] + [f"a2{i}" for i in range(1, self.n2a + 1)]
                + [f"c{i}" for i in range(1, self.poly_order)])

    def split(self, theta: np.ndarray) -> tuple[np.ndarray, ...]:
        """θ → (b1, a1, b2[j ≥ 2], a2, c) (views; this runs once per RGIA step)."""
        theta = np.asarray(theta, dtype=np.float64)
        bounds = self._bounds()
        return tuple(theta[start:stop] for start, stop in zip(bounds[:-1], bounds[1:]))

    def _bounds(self) -> tuple[int, ...]:
        cached = self.__dict__.get("_bounds_cache")
        if cached is None:
            cached = (0, *map(int, np.cumsum(self.sizes)))
            object.__setattr__(self, "_bounds_cache", cached)
        return cached

    def unpack(self, theta: np.ndarray) -> tuple[LTIModel, LTIModel, np.ndarray]:
        """θ → (L̂1, L̂2, poly) with b21 = 1 and poly = (1, c1, …, c_{p−1}) (powers 1 … p)."""
        b1, a1, b2, a2, c = self.split(theta)
        l1 = LTIModel((0.0,) * (self.q1 + 1) + tuple(map(float, b1)), (1.0,) + tuple(map(float, a1)))
        l2 = LTIModel((0.0,) * (self.q2 + 1) + (1.0,) + tuple(map(float, b2)),
                      (1.0,) + tuple(map(float, a2)))
        return l1, l2, np.concatenate(([1.0], c))

    def pack(self, l1: LTIModel, l2: LTIModel, poly: np.ndarray) -> np.ndarray:
        """Inverse of :meth:`unpack` for models already in the key-term normalisation."""
        b1 = np.asarray(l1.b)[self.q1 + 1:]
        b2 = np.asarray(l2.b)[self.q2 + 2:]
        return np.concatenate((b1, np.asarray(l1.a)[1:], b2, np.asarray(l2.a)[1:], np.asarray(poly)[1:]))


def polynomial(poly: np.ndarray, w1: np.ndarray) -> np.ndarray:
    """p(w1) = Σ_i poly[i−1]·w1^i, i = 1 … len(poly) (no constant: p(0) = 0 on ζ0)."""
    w1 = np.asarray(w1, dtype=np.float64)
    return np.polyval(np.concatenate((np.asarray(poly, dtype=np.float64)[::-1], [0.0])), w1)


def simulate_sandwich(l1: LTIModel, poly: np.ndarray, l2: LTIModel, u: np.ndarray) -> np.ndarray:
    """Free run of the step-1 model L̂1 → p → L̂2 from rest."""
    return l2.simulate(polynomial(poly, l1.simulate(u)))


def one_step_prediction(l1: LTIModel, poly: np.ndarray, l2: LTIModel, u: np.ndarray,
                        y: np.ndarray) -> np.ndarray:
    """ŷ(k | k−1): L2's equation with the measured past outputs and ŵ2 = p(L̂1 u).

    Eq. 10 in levels (eq. 10 itself works on increments, with ŵ estimated on line).
    """
    w2 = polynomial(poly, l1.simulate(u))
    y = np.asarray(y, dtype=np.float64)
    a = np.asarray(l2.a)
    return lfilter(np.asarray(l2.b), [1.0], w2) - lfilter(np.r_[0.0, a[1:]], [1.0], y)


def increments(x: np.ndarray) -> np.ndarray:
    """Δx(k) = x(k) − x(k−1) with x(−1) = 0 (the record starts at rest)."""
    x = np.asarray(x, dtype=np.float64)
    return np.diff(x, prepend=0.0)


@dataclass(frozen=True)
class NormalisedTruth:
    """True step-1 parameters in the identified (key-term) normalisation."""

    l1: LTIModel
    l2: LTIModel
    gain: float  # ŵ1 = gain·w1 (the H slope at the origin times b21)
    theta_linear: np.ndarray  # θ's linear-part entries (b1, a1, b2[j≥2], a2)


def normalise_truth(b1, a1, b2, a2, h_slope: float, orders: SandwichOrders | None = None
                    ) -> NormalisedTruth:
    """True (L1, H′(0), L2) → the normalisation step 1 identifies.

    ``b1, a1, b2, a2`` are full LTI coefficient vectors (``b`` with its leading delay
    zeros, ``a[0] = 1``), ``h_slope`` the slope of H's initial branch at the origin
    (for a Bouc–Wen H: d(1 − α)). With b21 the first nonzero entry of ``b2``,
    ŵ2 = w2·b21 and ŵ1 = w1·h_slope·b21, so L̂1 = h_slope·b21·L1, L̂2 = L2/b21; the
    denominators do not change.
    """
    orders = orders or SandwichOrders()
    b2 = np.asarray(b2, dtype=np.float64)
    b21 = float(b2[np.flatnonzero(b2)[0]])
    gain = float(h_slope) * b21
    l1 = LTIModel(tuple(gain * np.asarray(b1, dtype=np.float64)), tuple(map(float, a1)))
    l2 = LTIModel(tuple(b2 / b21), tuple(map(float, a2)))
    theta = np.concatenate((np.asarray(l1.b)[orders.q1 + 1:], np.asarray(l1.a)[1:],
                            np.asarray(l2.b)[orders.q2 + 2:], np.asarray(l2.a)[1:]))
    return NormalisedTruth(l1, l2, gain, theta)


class OnlineRegressor:
    """h(k) of eq. 15 for one pass over a record, with ŵ1, ŵ2 estimated on line (eq. 19–20).

    ``estimate(k, θ(k−1))`` extends Δŵ1, ŵ1, Δŵ2 to instant k; ``regressor(k)`` then
    reads only instants before k. Samples before the record are rest (zero).
    """

    def __init__(self, orders: SandwichOrders, du: np.ndarray, dy: np.ndarray) -> None:
        o = self.orders = orders
        self.pad = pad = o.q + max(o.n1b, o.n1a + 1, o.n2b, o.n2a) + 1
        self.du = np.concatenate((np.zeros(pad), du))
        self.dy = np.concatenate((np.zeros(pad), dy))
        self.powers = np.arange(2, o.poly_order + 1)
        self.reset()

    def reset(self) -> None:
        """Back to rest for a new pass: the intermediate estimates start from zero."""
        size = len(self.du)
        self.dw1, self.w1, self.dw2 = np.zeros(size), np.zeros(size), np.zeros(size)

    def estimate(self, k: int, theta: np.ndarray) -> None:
        o, i = self.orders, self.pad + k
        b1, a1, _, _, c = o.split(theta)
        lo = i - o.q1
        dw1 = b1 @ self.du[lo - o.n1b:lo][::-1] - a1 @ self.dw1[i - o.n1a:i][::-1]  # eq. 19
        self.dw1[i] = dw1
        self.w1[i] = self.w1[i - 1] + dw1
        self.dw2[i] = dw1 + c @ (self.w1[i] ** self.powers - self.w1[i - 1] ** self.powers)  # eq. 20

    def regressor(self, k: int) -> np.ndarray:
        o, i = self.orders, self.pad + k
        m = i - o.q2 - 1  # the key term's instant, k − q2 − 1
        return np.concatenate((
            self.du[i - o.q - o.n1b:i - o.q][::-1],
            -self.dw1[m - o.n1a:m][::-1],
            self.dw2[i - o.q2 - o.n2b:i - o.q2 - 1][::-1],
            -self.dy[i - o.n2a:i][::-1],
            self.w1[m] ** self.powers - self.w1[m - 1] ** self.powers,
        ))
