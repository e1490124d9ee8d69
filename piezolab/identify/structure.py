"""Structure of the linear parts chosen from the data: sensor offset, delay, orders of L̂1, L̂2.

XT fixes the orders and delays of L1 and L2 (``n1a = 2, n1b = 1, n2a = n2b = 2,
q1 = q2 = 0``) because they are known for its stage. A lab's stage has its own driver
(1st–3rd order, 0–3 samples of delay) and flexure, so here they are chosen from the
records, never assumed:

- **offset** c (:func:`rest_offset`): every record starts at rest and every stage has at
  least one sample of delay, so the first sample of each record is the sensor's reading
  at rest; their mean starts c, which the refinement then fits with everything else;
- **total delay** (:func:`estimate_delay`): the smallest input lag of an ARX model whose
  residual is near the best lag's (erring early; L̂1 gets :data:`SPARE_LEAD` numerator
  terms for it, and the search below may move the delay by a sample at a time). A
  rate-independent Ĥ commutes with a pure delay (its output depends on the path of its
  input only), so where the delay sits in the sandwich does not change its output: it is
  given to L̂1 and L̂2 keeps the one sample its key term b21 needs;
- **orders** (:func:`smallest_structures`, :func:`grown`): from a first-order driver and a
  one-mode flexure, and from a static L̂1 before the same flexure with free zeros (the
  Hammerstein shape), one more pole in L̂1 or in L̂2, or a sample more or less of delay, at
  a time, each candidate refined with the cheap parametric families and scored on the
  held-out record (``step2.fit_sandwich``), for as long as a larger structure lowers the
  held-out RMS error by more than :data:`PARSIMONY`. The linear structure hides behind the
  hysteresis model's misfit unless the family can fit the record, so a structure counts
  with the better of its families. The better of the two searches' ends goes on to the
  full refinement of every family, with the other when it scores within :data:`PARSIMONY`.

Every numerator has as many free terms as its denominator has poles (a zero-order-hold
discretisation of an n-th order driver has n numerator terms), L̂1's :data:`SPARE_LEAD` more
(a static L̂1 has one term and those); in the Hammerstein-shaped chain L̂2 has
:data:`SPARE_LEAD` more too.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Sequence

import numpy as np

from piezolab.models.lti import LTIModel

__all__ = ["LinearStructure", "MAX_ORDER", "PARSIMONY", "candidate_structures", "estimate_delay", "grown",
           "neutral_parts", "rest_offset", "smallest_structure", "smallest_structures"]

PARSIMONY = 0.05  # a larger structure must lower the held-out RMS error by more than 5 %
_FIR_LAGS = 16
DELAY_ARX_NB = 8  # input lags of the delay probe: nested enough that an early n_k contains the later ones
DELAY_TOLERANCE = 0.02  # residual above the best n_k still counted as near-best (chosen on the zoo: 2 % keeps all
# but one member at or before its true delay)
SPARE_LEAD = 2  # L̂1 numerator terms beyond its order: room for a delay estimated early


@dataclass(frozen=True)
class LinearStructure:
    """Orders and delays of the sandwich's linear parts (XT eq. 1–3's n1a, n1b, q1, n2a, n2b, q2).

    L̂1 = z^-(q1+1) (b11 + … + b1,n1b z^-(n1b−1)) / (1 + a11 z⁻¹ + … + a1,n1a z^-n1a);
    L̂2 = z^-(q2+1) (1 + b22 z⁻¹ + … + b2,n2b z^-(n2b−1)) / (1 + a21 z⁻¹ + … + a2,n2a z^-n2a).
    """

    n1a: int
    n1b: int
    q1: int  # −1: L̂1 has a direct term b10 u(k) (a stage whose total delay is one sample)
    n2a: int
    n2b: int
    q2: int = 0

    @property
    def n_params(self) -> int:
        """Free linear coefficients (b21 = 1 is fixed)."""
        return self.n1a + self.n1b + self.n2a + self.n2b - 1

    @property
    def total_delay(self) -> int:
        return self.q1 + self.q2 + 2

    def label(self) -> str:
        return f"L1 {self.n1a}/{self.n1b} q1={self.q1} · L2 {self.n2a}/{self.n2b} q2={self.q2}"

    def to_json(self) -> dict[str, int]:
        return asdict(self)


def rest_offset(records: Sequence[tuple[np.ndarray, np.ndarray]]) -> float:
    """The sensor's reading at rest: the mean of each record's first sample (µm).

    Sample 0 of a record played from rest cannot depend on its commands (every stage has at
    least one sample of delay); where the command stays at its first value for a while, the
    samples before it could act are at rest as well and are averaged too.
    """
    values = []
    for u, y in records:
        u, y = np.asarray(u, dtype=np.float64), np.asarray(y, dtype=np.float64)
        if not len(y):
            continue
        moved = np.flatnonzero(np.abs(u - u[0]) > 0)
        still = int(moved[0]) if len(moved) else len(u)
        # u(0) itself acts after the delay (≥ 1): the samples up to the first change are at rest
        # only when u(0) is the rest command 0.
        n_rest = max(1, min(still, len(y)) if abs(u[0]) == 0.0 else 1)
        values.append(y[:n_rest])
    if not values:
        raise ValueError("records: no samples to estimate the sensor offset from")
    return float(np.mean(np.concatenate(values)))


def estimate_delay(records: Sequence[tuple[np.ndarray, np.ndarray]], *, max_delay: int = 8) -> int:
    """Total delay of u → y in samples (≥ 1), erring early.

    An ARX(4, :data:`DELAY_ARX_NB`, n_k) model with an intercept is fitted (least squares on the equation error,
    every record, each from rest) for every n_k = 1 … ``max_delay``; the estimate is the
    smallest n_k whose residual is within :data:`DELAY_TOLERANCE` of the best one. A lag
    before the true delay only adds a coefficient near 0 (the residual barely changes), a lag
    after it loses the first response (the residual grows), so the smallest near-best n_k
    errs early — which the sandwich's spare numerator terms (:data:`SPARE_LEAD`) absorb.
    """
    def lagged(x: np.ndarray, lag: int) -> np.ndarray:
        return np.concatenate([np.zeros(lag), x[: len(x) - lag]]) if lag else x

    records = [(np.asarray(u, dtype=np.float64), np.asarray(y, dtype=np.float64)) for u, y in records]
    if sum(len(u) for u, _ in records) < 10 * (max_delay + 9):
        raise ValueError("records: too short to estimate the delay")
    target = np.concatenate([y for _, y in records])
    residuals = []
    for nk in range(1, max_delay + 1):
        design = np.vstack([np.column_stack([*(-lagged(y, i) for i in range(1, 5)),
                                             *(lagged(u, nk + j) for j in range(DELAY_ARX_NB)), np.ones(len(u))])
                            for u, y in records])
        coef = np.linalg.lstsq(design, target, rcond=None)[0]
        r = target - design @ coef
        residuals.append(float(r @ r))
    residuals = np.asarray(residuals)
    if not np.all(np.isfinite(residuals)) or residuals.min() <= 0.0 and residuals.max() <= 0.0:
        raise ValueError("records: the output does not follow the command, so no delay can be estimated")
    near = np.flatnonzero(residuals <= (1.0 + DELAY_TOLERANCE) * residuals.min())
    return int(near[0]) + 1


MAX_DELAY = 6  # samples of L̂1's delay q1 the search may reach
MAX_ORDER = 4  # per linear part: a driver of up to 3rd order, a flexure of 2nd plus a slow (creep) pole


def smallest_structures(total_delay: int, *, fixed_l1: bool = False, l1_delay: int = 0) -> list[LinearStructure]:
    """Where the searches start: :func:`smallest_structure`, and (L̂1 free) the same flexure
    behind a static L̂1 (a gain at the delay, :data:`SPARE_LEAD` terms of room) with
    :data:`SPARE_LEAD` more numerator terms in L̂2.

    The second is the Hammerstein shape inside the sandwich: every pole behind Ĥ and L̂2's
    zeros free, which a stage whose driver is fast against its flexure, or whose hysteresis
    acts on the driver's output nearly unfiltered, fits better than a pole in L̂1 (zoo members
    with a 3rd-order driver or an asymmetric play-type Ĥ, probe 2026-12-18). The two lattices
    do not meet (L̂2's numerator grows with its order in both), so each start grows its own
    chain (``step2.fit_sandwich``).
    """
    first = smallest_structure(total_delay, fixed_l1=fixed_l1, l1_delay=l1_delay)
    if fixed_l1:
        return [first]
    static = LinearStructure(0, 1 + SPARE_LEAD, first.q1, first.n2a, first.n2b + SPARE_LEAD, first.q2)
    return [first, static]


def smallest_structure(total_delay: int, *, fixed_l1: bool = False, l1_delay: int = 0) -> LinearStructure:
    """Where the search starts: the smallest physical piezo stage, a first-order driver (L̂1) and a
    second-order flexure (L̂2, one mode), at the estimated delay (``fixed_l1``: L̂1 is held, with
    ``l1_delay`` samples of delay, and L̂2 carries the rest)."""
    if fixed_l1:
        return LinearStructure(0, 1, 0, 2, 2 + SPARE_LEAD, max(total_delay - 1 - l1_delay, 0))
    return LinearStructure(1, 1 + SPARE_LEAD, max(total_delay - 2, -1), 2, 2, 0)


def grown(structure: LinearStructure, *, fixed_l1: bool = False) -> list[LinearStructure]:
    """The neighbours the search tries: one more pole (and numerator term) in L̂1 or in L̂2, up
    to :data:`MAX_ORDER`, and one sample more or less of delay."""
    out = []
    if not fixed_l1 and structure.n1a < MAX_ORDER:
        out.append(LinearStructure(structure.n1a + 1, structure.n1b + 1, structure.q1, structure.n2a,
                                   structure.n2b, structure.q2))
    if structure.n2a < MAX_ORDER + (1 if fixed_l1 else 0):
        out.append(LinearStructure(structure.n1a, structure.n1b, structure.q1, structure.n2a + 1,
                                   structure.n2b + 1, structure.q2))
    # one sample more or less of delay (the estimate may be off by one either way)
    if fixed_l1:
        out += [LinearStructure(0, 1, 0, structure.n2a, structure.n2b, q2) for q2 in
                (structure.q2 + 1, structure.q2 - 1) if 0 <= q2 <= MAX_DELAY]
    else:
        out += [LinearStructure(structure.n1a, structure.n1b, q1, structure.n2a, structure.n2b, structure.q2)
                for q1 in (structure.q1 + 1, structure.q1 - 1) if -1 <= q1 <= MAX_DELAY]
    return out


def candidate_structures(total_delay: int, *, l1_orders: Sequence[int] = (1, 2, 3),
                         l2_orders: Sequence[int] = (1, 2, 3), fixed_l1: bool = False) -> list[LinearStructure]:
    """The grid of (n1, n2) at the estimated total delay, fewest parameters first.

    ``fixed_l1`` (a Hammerstein model, L̂1 held): only L̂2 varies and carries the whole delay.
    """
    if fixed_l1:
        q2 = max(total_delay - 1, 0)
        grid = [LinearStructure(0, 1, 0, n2, n2, q2) for n2 in sorted({*l2_orders, max(l2_orders) + 1,
                                                                       max(l2_orders) + 2})]
    else:
        q1 = max(total_delay - 2, 0)
        grid = [LinearStructure(n1, n1, q1, n2, n2, 0) for n1 in l1_orders for n2 in l2_orders]
    return sorted(grid, key=lambda s: (s.n_params, s.n2a, s.n1a))


def neutral_parts(structure: LinearStructure, gain: float = 1.0) -> tuple[LTIModel, LTIModel]:
    """A start with no knowledge of the plant: poles at 0.5, 0, …; L̂1 of DC gain ``gain``, L̂2 with b21 = 1.

    The numerators' other terms start at 0.
    """
    def denominator(n: int) -> np.ndarray:
        return np.real(np.poly([0.5] + [0.0] * (n - 1))) if n > 0 else np.ones(1)

    a1, a2 = denominator(structure.n1a), denominator(structure.n2a)
    b1 = np.zeros(structure.q1 + 1 + structure.n1b)
    b1[structure.q1 + 1] = (gain if np.isfinite(gain) and gain > 0 else 1.0) * float(np.sum(a1))
    b2 = np.zeros(structure.q2 + 1 + structure.n2b)
    b2[structure.q2 + 1] = 1.0  # the key term b21 (XT §3.3)
    return LTIModel(tuple(map(float, b1)), tuple(map(float, a1))), LTIModel(tuple(map(float, b2)),
                                                                            tuple(map(float, a2)))
