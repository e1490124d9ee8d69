"""Linear parts by separable least squares: for given L̂1, L̂2 the best play weights are linear.

With Ĥ a Prandtl–Ishlinskii operator (a linear term and plays, non-negative weights), the
sandwich's output is linear in the weights once L̂1 and L̂2 are fixed:

.. math::

    \\hat y = c + p_0\\, \\hat L_2[\\hat w_1] + \\sum_i w_i\\, \\hat L_2\\bigl[F_{r_i}[\\hat w_1]\\bigr],
    \\qquad \\hat w_1 = \\hat L_1(u)

so for every candidate (L̂1, L̂2) the weights and the offset c are a non-negative least
squares problem, solved exactly, and only the few linear coefficients are searched
(variable projection, Golub & Pereyra 1973), with the plays' memory at rest ρ (Fᵢ from
ρ·rᵢ, :class:`~piezolab.models.hysteresis_models.GeneralizedPIHysteresis`: an asymmetric
hysteresis's first rise from rest). With ``curve``, two free-sign columns of a static curve
of ŵ1 stand in for Ĥ's output polynomial during the search; the Ĥ returned is the PI part
(the refinement fits the polynomial). This finds linear parts where the joint
refinement from a neutral start stalls in a local minimum: the weights are always the best
ones for the linear parts tried, so the search sees the linear parts' own error surface.

The result starts every family's refinement (:func:`~piezolab.identify.step2.fit_sandwich`).
Normalisation as the sandwich's: L̂1's key term holds the gain 1 (the plays' weights absorb
the scale, the thresholds follow ŵ1's range), L̂2's b21 = 1.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np
from scipy.optimize import least_squares, nnls
from scipy.signal import lfilter

from piezolab.hysteresis import play_from_rest
from piezolab.identify.hysteresis_fit import REST_MEMORY_BOUND, _single_blas
from piezolab.identify.structure import LinearStructure
from piezolab.models.hysteresis_models import GeneralizedPIHysteresis
from piezolab.models.lti import LTIModel
from piezolab.models.sandwich import SandwichModel

__all__ = ["PREISACH_LEVELS", "SEPARABLE_OPERATORS", "preisach_projection", "separable_sandwich"]

SEPARABLE_OPERATORS = 16  # plays of the projection (the refinement and the families take it from there)
_BIG = 1e3


def _unpack(structure: LinearStructure, theta: np.ndarray) -> tuple[LTIModel, LTIModel]:
    i = 0
    a1 = theta[i: i + structure.n1a]
    i += structure.n1a
    b1_rest = theta[i: i + structure.n1b - 1]
    i += structure.n1b - 1
    a2 = theta[i: i + structure.n2a]
    i += structure.n2a
    b2_rest = theta[i: i + structure.n2b - 1]
    b1 = np.r_[np.zeros(structure.q1 + 1), 1.0, b1_rest]
    b2 = np.r_[np.zeros(structure.q2 + 1), 1.0, b2_rest]
    return (LTIModel(tuple(map(float, b1)), (1.0, *map(float, a1))),
            LTIModel(tuple(map(float, b2)), (1.0, *map(float, a2))))


def _pack(structure: LinearStructure, l1: LTIModel, l2: LTIModel) -> np.ndarray:
    """θ of (L̂1, L̂2), L̂1's numerator divided by its key term (the gain goes to the weights)."""
    b1, b2 = np.asarray(l1.b, dtype=np.float64), np.asarray(l2.b, dtype=np.float64)
    k1, k2 = structure.q1 + 1, structure.q2 + 1
    key1 = b1[k1] if len(b1) > k1 and b1[k1] != 0 else 1.0
    key2 = b2[k2] if len(b2) > k2 and b2[k2] != 0 else 1.0

    def part(values, start, n):
        out = np.zeros(n)
        values = np.asarray(values, dtype=np.float64)[start: start + n]
        out[: len(values)] = values
        return out

    return np.r_[part(l1.a, 1, structure.n1a), part(b1 / key1, k1 + 1, structure.n1b - 1),
                 part(l2.a, 1, structure.n2a), part(b2 / key2, k2 + 1, structure.n2b - 1)]


def _nnls_normal(a: np.ndarray, y: np.ndarray) -> np.ndarray | None:
    """argmin ‖a x − y‖, x ≥ 0, through the m × m normal equations: with aᵀa = RᵀR the same
    minimiser is that of ‖R x − R⁻ᵀ aᵀy‖ (m ≈ 20 columns, n ≈ 10⁴ rows: 30× faster)."""
    gram = a.T @ a
    gram[np.diag_indices_from(gram)] += 1e-12 * max(float(np.trace(gram)), 1e-300)
    try:
        r = np.linalg.cholesky(gram).T
    except np.linalg.LinAlgError:
        return None
    target = np.linalg.solve(r.T, a.T @ y)
    return nnls(r, target, maxiter=50 * a.shape[1])[0]


def _stable(a: tuple[float, ...]) -> bool:
    return len(a) <= 1 or bool(np.all(np.abs(np.roots(a)) < 0.9995))


class _Projection:
    """The weights' NNLS for given linear parts, on every record."""

    def __init__(self, records, structure: LinearStructure, n_operators: int,
                 fixed_l1: LTIModel | None = None, curve: bool = False) -> None:
        self.curve = curve
        self.records = [(np.asarray(u, dtype=np.float64), np.asarray(y, dtype=np.float64)) for u, y in records]
        self.structure = structure
        self.fixed_l1 = fixed_l1
        self.n_operators = n_operators
        self.y = np.concatenate([y for _, y in self.records])

    def solve(self, theta: np.ndarray):
        rho = float(theta[-1])  # the plays' memory at rest, searched with the linear parts
        l1, l2 = _unpack(self.structure, theta[:-1])
        if self.fixed_l1 is not None:  # a Hammerstein model: L̂1 held, θ holds L̂2 only
            l1 = self.fixed_l1
        if not (_stable(l1.a) and _stable(l2.a)):
            return None
        w1s = [l1.simulate(u) for u, _ in self.records]
        span = max(float(np.max(np.abs(w))) for w in w1s)
        if not np.isfinite(span) or span <= 0.0:
            return None
        thresholds = np.arange(1, self.n_operators + 1) * (span / (self.n_operators + 1))
        blocks = []
        for w in w1s:
            features = np.vstack([w[None, :], play_from_rest(w, thresholds, rho).T])  # rows: filtered along the last axis
            if self.curve:
                # Free-sign columns for a static output curve (S z², S z³, z = ŵ1/S): without them
                # the linear parts found bend to stand in for Ĥ's output polynomial, and the
                # refinement does not get them back (zoo-pi-asym, cubic output: the projection
                # from the plant's own linear parts drifted to 6.6× their RMS error; with them, 2.3×).
                z = w / span
                curve = np.vstack([span * z ** 2, span * z ** 3])
                features = np.vstack([features, curve, -curve])
            blocks.append(lfilter(l2.b, l2.a, features, axis=-1))
        a = np.hstack(blocks)
        ones = np.ones((1, a.shape[1]))
        design = np.vstack([a, ones, -ones]).T  # the offset c = c₊ − c₋, free in sign
        scale = np.maximum(np.sqrt(np.sum(design * design, axis=0)), 1e-300)
        coef = _nnls_normal(design / scale, self.y) / scale
        if coef is None or not np.all(np.isfinite(coef)):
            return None
        residual = design @ coef - self.y
        return residual, l1, l2, thresholds, coef, rho

    def residual(self, theta: np.ndarray) -> np.ndarray:
        solved = self.solve(theta)
        if solved is None:
            return np.full(len(self.y), _BIG)
        return np.clip(solved[0], -_BIG, _BIG)


@_single_blas
def separable_sandwich(records: Sequence[tuple[np.ndarray, np.ndarray]], structure: LinearStructure,
                       start: tuple[LTIModel, LTIModel], *, n_operators: int = SEPARABLE_OPERATORS,
                       max_nfev: int = 60, degree: int = 3, fixed_l1: LTIModel | None = None,
                       curve: bool = False) -> SandwichModel:
    """Linear parts of the given ``structure`` from ``start`` by variable projection; returns the
    sandwich with its generalised-PI Ĥ (weights from the projection, output polynomial of
    ``degree`` started at the identity) and offset, ready for the joint refinement. ``fixed_l1``:
    L̂1 held at this model (a Hammerstein model, ``structure`` with ``n1a = 0, n1b = 1``): only L̂2
    is searched. ``curve``: two free-sign columns of a static curve of ŵ1 stand in for Ĥ's
    output polynomial during the search (the Ĥ returned is the PI part alone)."""
    if fixed_l1 is not None and (structure.n1a, structure.n1b) != (0, 1):
        raise ValueError("structure: with a fixed L1 the structure has n1a = 0 and n1b = 1 (L1 is not searched)")
    projection = _Projection(records, structure, n_operators, fixed_l1, curve)
    theta0 = np.r_[_pack(structure, *start), 0.0]
    if projection.solve(theta0) is None:  # an unstable or degenerate start: the neutral one
        from piezolab.identify.structure import neutral_parts

        theta0 = np.r_[_pack(structure, *neutral_parts(structure)), 0.0]
    bound = np.r_[np.full(len(theta0) - 1, np.inf), REST_MEMORY_BOUND]
    solution = least_squares(projection.residual, theta0, method="trf", x_scale="jac", diff_step=1e-6,
                             max_nfev=max_nfev, bounds=(-bound, bound))
    solved = projection.solve(solution.x)
    if solved is None:
        raise ValueError("separable: no stable linear parts found from the start")
    residual, l1, l2, thresholds, coef, rest_memory = solved
    linear, weights, offset = float(coef[0]), coef[1: n_operators + 1], float(coef[-2] - coef[-1])
    if linear <= 0.0:  # the PI part must stay invertible: a small positive linear term
        linear = 1e-3 * max(float(np.sum(weights)), 1e-6)
    w2_scale = max(float(np.max(np.abs(linear * l1.simulate(records[0][0])))), 1e-6)
    h = GeneralizedPIHysteresis(tuple(map(float, thresholds)), tuple(map(float, weights)), linear,
                                (0.0,) * (degree - 1), w2_scale, None, rest_memory)
    info = {"start": "separable", "separable_rms": float(np.sqrt(np.mean(residual ** 2))),
            "separable_nfev": int(solution.nfev)}
    return SandwichModel(l1, h, l2, fitted_on=info, offset=offset)


# Grid sizes the discretised Preisach family is projected with at the pinned linear parts; the
# held-out record chooses (more cells follow the loops more closely and leave more cells that
# the records never switch).
PREISACH_LEVELS = (12, 16, 24)


def preisach_projection(records: Sequence[tuple[np.ndarray, np.ndarray]], l1: LTIModel, l2: LTIModel, *,
                        n_levels: int = 16, ridge: float = 1e-6, min_linear: float = 1e-3,
                        fit_offset: bool = True, offset: float = 0.0) -> SandwichModel:
    """The sandwich with a discretised Preisach Ĥ whose weights are exact for (L̂1, L̂2).

    ŷ = c + L̂2[p0·ŵ1 + Σ μ_ij s_ij[ŵ1]] is linear in (c, p0, μ) once ŵ1 = L̂1(u) and L̂2 are
    fixed, so the weights are the non-negative ridge fit
    (:func:`~piezolab.identify.hysteresis_fit.nonnegative_ridge`) of the measured output itself,
    with no reconstruction of ŵ2 (whose noise the inverse of L̂2 amplifies). The grid spans
    the ŵ1 range of the records (:func:`~piezolab.identify.hysteresis_fit.preisach_grid`). With
    ``fit_offset`` the offset c is fitted too (free sign), else held at ``offset``.
    """
    from piezolab.hysteresis import kp_hysterons
    from piezolab.identify.hysteresis_fit import nonnegative_ridge, preisach_grid
    from piezolab.models.hysteresis_models import PreisachHysteresis

    records = [(np.asarray(u, dtype=np.float64), np.asarray(y, dtype=np.float64)) for u, y in records]
    w1s = [l1.simulate(u) for u, _ in records]
    levels, width = preisach_grid([(w, w) for w in w1s], n_levels)
    design = np.vstack([lfilter(l2.b, l2.a, np.column_stack([w, kp_hysterons(w, levels, width)]), axis=0)
                        for w in w1s])
    y = np.concatenate([y for _, y in records]) - (0.0 if fit_offset else offset)
    y_lin = design[:, 0]  # L̂2[ŵ1]: the linear term's column
    p_min = min_linear * abs(float(y_lin @ y) / max(float(y_lin @ y_lin), 1e-300))
    target = y - p_min * y_lin
    if fit_offset:
        theta = nonnegative_ridge(np.column_stack([np.ones(len(y)), design]), target, ridge, free=1)
        c, theta = float(theta[0]), theta[1:]
    else:
        c, theta = float(offset), nonnegative_ridge(design, target, ridge)
    if not np.all(np.isfinite(theta)):
        raise ValueError("preisach: the weights' least-squares problem has no finite solution")
    h = PreisachHysteresis(tuple(map(float, levels)), float(width), tuple(map(float, theta[1:])),
                           float(theta[0] + p_min))
    residual = design @ theta + (c if fit_offset else 0.0) - target
    info = {"start": "preisach projection", "n_levels": int(n_levels), "ridge": float(ridge),
            "projection_rms": float(np.sqrt(np.mean(residual ** 2)))}
    return SandwichModel(l1, h, l2, fitted_on=info, offset=c)
