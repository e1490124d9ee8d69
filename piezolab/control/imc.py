"""Internal model control with an identified sandwich model (XT §4, Fig. 4, eq. 26–36).

.. math::

    G_p = \\hat L_2 \\hat H \\hat L_1,\\qquad G_c = \\hat L_2^{-1} \\hat H^{-1} \\hat L_1^{-1},\\qquad
    d_m(k) = y(k) - y_p(k),\\qquad F(z^{-1}) = \\left(\\frac{1 - a_F}{1 - a_F z^{-1}}\\right)^n

G_p runs in parallel with the plant on the applied (clamped) command, so y_p(k) is the
model's output for u(0…k−1). G_c is built from the parts: L̂1⁻¹ from the coefficients
(eq. 26), Ĥ⁻¹ the model's ``h_inverse`` (or the analytic ``h.inverse()``), L̂2⁻¹ (eq. 27;
eq. 28 when L̂2 has zeros on or outside the unit circle: they are dropped and their static
gain kept, :func:`approximate_inverse`). A Hammerstein model is a sandwich with a static
L̂1 (XT 5.1). F is erratum 6's filter (F(1) = 1).

**Preview.** The inverses need the target P samples ahead, P = the model's delay (the
leading zeros of L̂1 and L̂2: 2 for the stage). XT's eq. 28 drops the delay, so y lags r
by P samples (0.64 µm on the XT reference, PAPER-NOTES note 11). The reference is
designed in advance, so the controller may look ahead: given the whole ``reference``,
it aims y(k + P) at r(k + ``preview_samples``) (``preview="delay"``: P, no lag; 0: the
paper's eq. 28 as printed; beyond the end the last sample is held). Without a reference
— or in :meth:`hold` mode, which the tracking runner uses while pre-positioning on a
constant target — the r passed to :meth:`step` is taken as held constant.

**Forms** (PAPER-NOTES note 12). ``form="one_dof"`` is Fig. 4: the target is
F(r(k+p) − d_m(k)), so F filters the reference too and lags a ramp of s µm/sample by
s·a_F/(1 − a_F) for n = 1. ``form="two_dof"`` (default): r(k+p) − F(d_m)(k) — F only acts
on the disturbance estimate (robustness, eq. 35) and the reference goes through with
preview. F starts in steady state at its first input (``filter_start="steady"``), so both
forms give the same commands for a constant r; ``"rest"`` starts it at 0.

Commands are clamped to [``u_min``, ``u_max``]; the model sees the clamped value and G_c
is back-calculated to it (:meth:`InverseChain.back_calculate`), so a saturated start winds
up neither d_m nor the inverse's hysteresis memory. F is left alone (it has no integrator),
so the two forms agree for a constant r with or without saturation.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from piezolab.control._stepping import LTIBlock, block_for, solve_input
from piezolab.control.base import PreviewReference, from_json_checked, register_controller, resolve_preview
from piezolab.control.imc_filter import imc_filter
from piezolab.models import model_from_json
from piezolab.models.lti import LTIModel
from piezolab.models.sandwich import SandwichModel

__all__ = ["ApproximateInverse", "IMCController", "InverseChain", "ModelChain", "approximate_inverse",
           "as_sandwich_model", "h_inverse_of", "resolve_preview", "without_one_delay"]

FORMS = ("one_dof", "two_dof")
_FIELDS = ("model", "a_f", "n", "form", "preview", "reference", "filter_start", "u_min", "u_max")


def as_sandwich_model(model) -> SandwichModel:
    if isinstance(model, dict):
        model = model_from_json(model)
    if not isinstance(model, SandwichModel):
        raise TypeError(f"model: a SandwichModel (or its JSON) is required, got {type(model).__name__}")
    return model


def h_inverse_of(model: SandwichModel):
    """Ĥ⁻¹: the model's own ``h_inverse``, else the analytic inverse of Ĥ if it has one."""
    if model.h_inverse is not None:
        return model.h_inverse
    if hasattr(model.h, "inverse"):
        return model.h.inverse()
    raise ValueError(f"model.h_inverse: the model carries no Ĥ⁻¹ and {type(model.h).__name__} has no "
                     "analytic inverse; identify it with inverse='selected'")


# --------------------------------------------------------------------------- inverses (XT eq. 26–28)


# A zero of L with Re z < 0 and |z| > this radius becomes a pole of L⁻¹ that alternates sign
# sample by sample and loses less than half its amplitude every two samples (0.7² ≈ 0.5): the
# inverse then rings near the Nyquist frequency (a zero at −0.98 rings for ~200 samples),
# the command saturates rail to rail and the loop is lost (seen on a zoo member with a
# lightly damped flexure: 74 µm, and 0.50 µm with these zeros dropped). Such "ringing" zeros
# are dropped like the non-minimum-phase ones, their static gain kept (Dahlin's rule for
# ringing controller poles). Faster-decaying ones are kept: dropping a zero costs phase, and
# a pair at |z| 0.52 dropped took a Hammerstein IMC from 0.077 to 0.270 µm.
RINGING_RADIUS = 0.7


@dataclass(frozen=True)
class ApproximateInverse:
    """L⁻¹ ≈ A(z) / (B′_in(z) · B′_out(1)) of L = z^(−delay) B′(z)/A(z), B′ = B′_in · B′_out.

    ``b``, ``a``: the inverse's coefficients (causal, no delay); ``delay``: the samples
    removed (the caller previews by them); ``dropped_zeros``: the zeros of B′ with
    |z| ≥ 1 (non-minimum phase, not invertible) or ringing ones (Re z < 0, |z| >
    :data:`RINGING_RADIUS`); ``kept_gain`` = B′_out(1), the static
    gain of the dropped part, divided out so that L(1)·L⁻¹(1) = 1.
    """

    b: tuple[float, ...]
    a: tuple[float, ...]
    delay: int
    dropped_zeros: tuple[complex, ...]
    kept_gain: float


def approximate_inverse(model: LTIModel) -> ApproximateInverse:
    """XT eq. 26/27 for an invertible B′ (exact, up to the delay), eq. 28 otherwise.

    XT writes the approximation as L2+(1)·L2−⁻¹; for the stage (a pure delay, L2+(1) = 1)
    that is the same as dividing by the dropped part's static gain, which is what keeps
    the overall static gain exact when there are non-minimum-phase zeros too.
    """
    b = np.trim_zeros(np.asarray(model.b, dtype=np.float64), "b")
    a = np.asarray(model.a, dtype=np.float64)
    delay = model.delay
    if delay >= len(b):
        raise ValueError("approximate_inverse: the numerator is all zero")
    bp = b[delay:]
    zeros = np.roots(bp) if len(bp) > 1 else np.empty(0, complex)
    outside = (np.abs(zeros) >= 1.0) | ((zeros.real < 0.0) & (np.abs(zeros) > RINGING_RADIUS))
    floats = lambda v: tuple(float(x) for x in v)  # noqa: E731
    if not np.any(outside):
        return ApproximateInverse(floats(a / bp[0]), floats(bp / bp[0]), delay, (), 1.0)
    b_in = np.atleast_1d(np.real(np.poly(zeros[~outside])))  # monic (1 when every zero is dropped)
    kept = float(np.real(np.prod(1.0 - zeros[outside])))
    return ApproximateInverse(floats(a / (bp[0] * kept)), floats(b_in), delay,
                              tuple(complex(z) for z in zeros[outside]), kept)


def without_one_delay(l1: LTIModel, l2: LTIModel) -> tuple[LTIModel, LTIModel]:
    """(L1′, L2′) with one sample of the chain's delay removed (from L1 when it has one).

    L2′ H L1′ = z·(L2 H L1): stepped with u(k) it returns the model's y(k+1).
    """
    if l1.delay >= 1:
        return LTIModel(tuple(l1.b[1:]) or (0.0,), l1.a), l2
    if l2.delay >= 1:
        return l1, LTIModel(tuple(l2.b[1:]) or (0.0,), l2.a)
    raise ValueError("model: L̂2 Ĥ L̂1 must have at least one sample of delay (an IMC model in parallel "
                     "with the plant needs y_p(k) before u(k))")


class ModelChain:
    """G_p stepped with u(k), returning the model's y(k + 1) (one sample of delay taken out)."""

    __slots__ = ("l1", "h", "l2")

    def __init__(self, model: SandwichModel) -> None:
        l1, l2 = without_one_delay(model.l1, model.l2)
        self.l1, self.h, self.l2 = LTIBlock(l1.b, l1.a), block_for(model.h), LTIBlock(l2.b, l2.a)

    def reset(self) -> None:
        for block in (self.l1, self.h, self.l2):
            block.reset()

    def step(self, u: float) -> float:
        return self.l2.step(self.h.step(self.l1.step(u)))


class InverseChain:
    """G_c = L̂1⁻¹ Ĥ⁻¹ L̂2⁻¹ with both delays taken out: stepped with the target for y(k + P),
    it returns u(k). ``delay`` = P.

    :meth:`back_calculate` re-takes the last step as if the chain had returned the clamped
    command: its states then describe the path the plant was really sent, so after a
    saturated start G_c stays the inverse of G_p (otherwise Ĥ⁻¹'s memory would follow the
    unreachable demand while Ĝ_p's Ĥ follows the applied command, and the IMC would keep
    the difference as a tracking error: 0.3 µm after pre-positioning from rest).
    """

    __slots__ = ("l2_inv", "h_inv", "l1_inv", "delay", "inverses", "_s2", "_s1")

    def __init__(self, model: SandwichModel) -> None:
        i1, i2 = approximate_inverse(model.l1), approximate_inverse(model.l2)
        self.inverses = {"l1": i1, "l2": i2}
        self.delay = i1.delay + i2.delay
        self.l2_inv, self.l1_inv = LTIBlock(i2.b, i2.a), LTIBlock(i1.b, i1.a)
        self.h_inv = block_for(h_inverse_of(model))
        self._s2 = self._s1 = 0.0

    def reset(self) -> None:
        for block in (self.l2_inv, self.h_inv, self.l1_inv):
            block.reset()

    def step(self, target: float) -> float:
        self.l2_inv.save()
        self.h_inv.save()
        self.l1_inv.save()
        self._s2 = s2 = self.l2_inv.step(target)
        self._s1 = s1 = self.h_inv.step(s2)
        return self.l1_inv.step(s1)

    def back_calculate(self, u: float) -> float:
        """Redo the last step so that it returns ``u``; returns the target that gives it."""
        l1 = self.l1_inv
        l1.restore()
        s1 = l1.input_for(u)
        l1.step(s1)
        s2 = solve_input(self.h_inv, s1, self._s2, self._s1)
        l2 = self.l2_inv
        l2.restore()
        target = l2.input_for(s2)
        l2.step(target)
        return target


@register_controller("imc")
class IMCController(PreviewReference):
    """XT's IMC on one axis; see the module docstring.

    ``model``: a :class:`SandwichModel` (or its JSON) with Ĥ⁻¹. ``a_f``, ``n``: F.
    ``form``: "two_dof" (default) or "one_dof" (Fig. 4). ``preview``: "delay" or samples.
    ``reference``: the whole reference (µm) for the preview; sample k of it is used at
    the k-th :meth:`step` after :meth:`reset` or :meth:`start_reference`.
    """

    _preview_name = "imc"
    NAN_MESSAGE = "imc: the inverse model returned NaN"

    def __init__(self, model, *, a_f: float = 0.355, n: int = 1, form: str = "two_dof", preview="delay",
                 reference=None, filter_start: str = "steady", u_min: float = 0.0, u_max: float = 10.0) -> None:
        self.model = as_sandwich_model(model)
        if form not in FORMS:
            raise ValueError(f"imc.form: must be one of {list(FORMS)}, got {form!r}")
        if filter_start not in ("steady", "rest"):
            raise ValueError(f"imc.filter_start: must be 'steady' or 'rest', got {filter_start!r}")
        for name, value in (("a_f", a_f), ("u_min", u_min), ("u_max", u_max)):
            if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
                raise ValueError(f"imc.{name}: must be a finite number, got {value!r}")
        if not u_min < u_max:
            raise ValueError(f"imc.u_min: must be below u_max={u_max}, got {u_min}")
        self.a_f, self.n, self.form, self.filter_start = float(a_f), int(n), form, filter_start
        self.u_min, self.u_max = float(u_min), float(u_max)
        b, a = imc_filter(self.a_f, self.n)  # checks a_F in [0, 1) and n ≥ 1
        self._filter = LTIBlock(b, a)
        self._gp = ModelChain(self.model)
        self._gc = InverseChain(self.model)
        self._set_preview(preview, self._gc.delay, reference)
        self._two_dof = form == "two_dof"
        self.reset()

    # ------------------------------------------------------------------ modes

    def reset(self) -> None:
        """Rest: model, inverse and filter at 0; following the reference from its sample 0 (if any)."""
        self._gp.reset()
        self._gc.reset()
        self._filter.reset()
        self._yp = 0.0
        self._first = self.filter_start == "steady"
        self._reset_preview()
        self.last_d_m = 0.0
        self.saturated = 0

    # ------------------------------------------------------------------ running

    def step(self, y: float, r: float) -> float:
        d_m = y - self._yp
        ahead = self._ahead(r)
        f = self._filter
        if self._two_dof:
            if self._first:
                f.set_steady(d_m)
            target = ahead - f.step(d_m)
        else:
            x = ahead - d_m
            if self._first:
                f.set_steady(x)
            target = f.step(x)
        self._first = False
        gc = self._gc
        u = gc.step(target)
        if u > self.u_max or u < self.u_min:
            u = self.u_max if u > self.u_max else self.u_min
            gc.back_calculate(u)
            self.saturated += 1
        elif u != u:
            raise FloatingPointError(self.NAN_MESSAGE)
        self._yp = self._gp.step(u)
        self.last_d_m = d_m
        return u

    # ------------------------------------------------------------------ JSON

    def to_json(self) -> dict[str, Any]:
        return {"type": "imc", "model": self.model.to_json(), "a_f": self.a_f, "n": self.n, "form": self.form,
                "preview": self.preview, "preview_samples": self.preview_samples, "delay": self.delay,
                "reference": None if self.reference is None else self.reference.tolist(),
                "filter_start": self.filter_start, "u_min": self.u_min, "u_max": self.u_max}

    @classmethod
    def from_json(cls, data: dict[str, Any]) -> "IMCController":
        return from_json_checked(cls, data, "imc", _FIELDS, derived=("preview_samples", "delay"))
