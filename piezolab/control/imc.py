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

**Dropped zeros.** What eq. 28 drops still costs phase: L̂·L̂⁻¹ is B′_out(z⁻¹)/B′_out(1),
a lag. With a stored reference and ``dropped_zeros="zpetc"`` (default) the reference the
preview reads is multiplied by the adjoint B′_out(z)/B′_out(1) (Tomizuka's zero-phase error
tracking, :func:`zero_phase_reference`; one more sample of look-ahead per zero); the
disturbance path keeps eq. 28. ``"gain"`` is eq. 28 as printed.

**Forms** (PAPER-NOTES note 12). ``form="one_dof"`` is Fig. 4: the target is
F(r(k+p) − d_m(k)), so F filters the reference too and lags a ramp of s µm/sample by
s·a_F/(1 − a_F) for n = 1. ``form="two_dof"`` (default): r(k+p) − F(d_m)(k) — F only acts
on the disturbance estimate (robustness, eq. 35) and the reference goes through with
preview. F starts in steady state at its first input (``filter_start="steady"``), so both
forms give the same commands for a constant r; ``"rest"`` starts it at 0.

Commands are clamped to [``u_min``, ``u_max``]; the model sees the clamped value and G_c
is back-calculated to it (:func:`piezolab.control._stepping._back_calculate`), so a
saturated start winds up neither d_m nor the inverse's hysteresis memory. F is left alone
(it has no integrator), so the two forms agree for a constant r with or without saturation.

**Governor.** Back-calculation alone is greedy: at the next sample G_c is asked for the
whole wanted target again, and its deadbeat inverse of a lightly damped L̂2 demands that
the ringing the clamped command excited be cancelled at once. That saturates again; on a
flexure at ζ ≈ 0.02 it locked into a rail-to-rail limit cycle (4.6 kHz, 42 µm, bench
tracking of 2026-12-18 on zoo-resonant), and a 10 µm step limit-cycled on a Duhem-type
plant. So the deficit a saturation leaves — the wanted target less the target the clamped
command reaches, D — is handed back to G_c gradually: G_c is given target − D(k) with
D(k) = 2λ D(k−1) − λ² D(k−2), restarted at rest from each new deficit (critically
damped: the governed target has no jump in slope). λ = a_F, the filter's pole: a deficit
is recovered at the speed the loop rejects a disturbance; a_F = 0 is the greedy scheme.
Without saturation D stays 0 and nothing changes. This is the conditioning technique with
a filter on the realisable reference (Walgama, Rönnbäck & Sternby 1992), here on the target
of the nonlinear inverse.

**One implementation.** The controller's state — F, Ĝ_p, G_c, the preview — lives in the
slot arrays of a :class:`~piezolab.control._stepping.KernelState`, and :meth:`~IMCController.step`
is the kernel the compiled loops run on their copies of those arrays
(:func:`piezolab.control._stepping._imc_step`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from piezolab.control import _stepping as S
from piezolab.control._stepping import LTIBlock, block_for
from piezolab.control.base import PreviewReference, from_json_checked, register_controller, resolve_preview
from piezolab.control.imc_filter import imc_filter
from piezolab.models import model_from_json
from piezolab.models.hysteresis_models import ExpandedInputNNHysteresis
from piezolab.models.lti import LTIModel
from piezolab.models.sandwich import SandwichModel

__all__ = ["ApproximateInverse", "DROPPED_ZEROS", "H_INVERSES", "IMCController", "InverseChain", "ModelChain", "approximate_inverse",
           "as_sandwich_model", "h_inverse_block", "h_inverse_of", "resolve_preview", "without_one_delay", "zero_phase_reference"]

FORMS = ("one_dof", "two_dof")
DROPPED_ZEROS = ("zpetc", "gain")  # how a stored reference meets the zeros the inverses drop
H_INVERSES = ("auto", "model", "solve")  # where G_c's Ĥ⁻¹ comes from (:func:`h_inverse_block`)
_FIELDS = ("model", "a_f", "n", "form", "preview", "reference", "filter_start", "dropped_zeros", "h_inverse",
           "u_min", "u_max")


def check_dropped_zeros(name: str, value) -> str:
    if value not in DROPPED_ZEROS:
        raise ValueError(f"{name}.dropped_zeros: must be one of {list(DROPPED_ZEROS)}, got {value!r}")
    return value


def check_h_inverse(name: str, value) -> str:
    if value not in H_INVERSES:
        raise ValueError(f"{name}.h_inverse: must be one of {list(H_INVERSES)}, got {value!r}")
    return value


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


def h_inverse_block(model: SandwichModel, mode: str = "auto", u_range: tuple[float, float] = (0.0, 10.0)):
    """G_c's per-sample Ĥ⁻¹: ``"model"`` the model's own (:func:`h_inverse_of`); ``"solve"`` the
    input that gives the wanted output of the model's forward Ĥ, found per sample from Ĥ's own
    state (:func:`piezolab.control._stepping._solved_step`), so that G_c is Ĝ_p⁻¹ exactly;
    ``"auto"`` (default) solves where Ĥ is the expanded-input network — its inverse is a second,
    separately fitted network, not Ĥ's inverse — and takes the model's exact inverse elsewhere.

    The solution is searched within L̂1's static image of the rated commands ``u_range``,
    widened by half its span on either side (L̂1's transients): no command in range reaches
    an Ĥ input far beyond it, so an answer there could not be applied anyway.

    Why: on the plant zoo's members whose selected family is the network, the inverse network
    took the sandwich IMC to 8.72 µm on the XT reference (zoo-rate; 8.69 on zoo-bw-asym) and
    solving Ĥ to 0.610 (0.742) (bench tracking 2026-12-18T15:48Z against 19:07:47Z); the
    exact inverses of the other families are Ĥ's inverse already.
    """
    if mode == "auto":
        mode = "solve" if isinstance(model.h, ExpandedInputNNHysteresis) else "model"
    if mode != "solve":
        return block_for(h_inverse_of(model))
    ends = sorted(model.l1.dc_gain * float(u) for u in u_range)
    span = ends[1] - ends[0]
    return S.solved_inverse(model.h, (ends[0] - 0.5 * span, ends[1] + 0.5 * span))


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


def zero_phase_reference(reference: np.ndarray, zeros) -> np.ndarray:
    """The reference shaped by B′_out(z)/B′_out(1): Tomizuka's zero-phase error tracking (ZPETC).

    An inverse that drops the zeros z_i of B′_out (B′_out(z⁻¹) = Π(1 − z_i z⁻¹)) and keeps
    their static gain (:func:`approximate_inverse`, XT eq. 28) leaves L·L⁻¹ = B′_out(z⁻¹)/B′_out(1):
    unit gain at DC but a phase lag, which on a moving reference is a tracking error that
    no feedback sees in time (0.11 µm on a zoo plant whose model validates at 0.02). Since
    the reference is known in advance, it is multiplied by the adjoint factor
    B′_out(z)/B′_out(1) = Π(1 − z_i z)/(1 − z_i), which looks one sample further ahead per
    zero: r̃(j) = Σ_m p_m r(j + m) / p(1) with p(x) = Π(1 − z_i x); the product with the
    dropped part is then zero phase (Tomizuka 1987). Past the end the last sample is held,
    so a constant reference is left unchanged.
    """
    r = np.asarray(reference, dtype=np.float64)
    zeros = tuple(zeros)
    if not zeros:
        return r.copy()
    p = np.ones(1, dtype=complex)
    for z in zeros:
        p = np.convolve(p, np.array([1.0, -complex(z)]))  # increasing powers of the advance
    p = np.real(p)  # the zeros come in conjugate pairs
    n = len(p) - 1
    padded = np.concatenate([r, np.full(n, r[-1])])
    out = sum(p[m] * padded[m:m + len(r)] for m in range(n + 1))
    return out / float(np.sum(p))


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
    """G_p stepped with u(k), returning the model's y(k + 1) (one sample of delay taken out).

    Per-sample blocks (:func:`block_for`); :meth:`slots` puts them, at rest, into a
    controller's kernel slots (``P1_*``, ``PH_*``, ``P2_*``), where the IMC's kernel steps them.
    """

    __slots__ = ("l1", "h", "l2")

    def __init__(self, model: SandwichModel) -> None:
        l1, l2 = without_one_delay(model.l1, model.l2)
        self.l1, self.h, self.l2 = LTIBlock(l1.b, l1.a), block_for(model.h), LTIBlock(l2.b, l2.a)

    def reset(self) -> None:
        for block in (self.l1, self.h, self.l2):
            block.reset()

    def step(self, u: float) -> float:
        return self.l2.step(self.h.step(self.l1.step(u)))

    def slots(self, floats: list[np.ndarray], ints: list[np.ndarray]) -> int:
        """Ĝ_p's coefficients and state into a controller's slots; returns Ĥ's kind."""
        S.lti_slots(self.l1, floats, S.P1_B, S.P1_A, S.P1_Z)
        S.lti_slots(self.l2, floats, S.P2_B, S.P2_A, S.P2_Z)
        kind, floats[S.PH_P], floats[S.PH_S], ints[S.PH_L] = S.flat_hysteresis(self.h)
        return kind


class InverseChain:
    """G_c = L̂1⁻¹ Ĥ⁻¹ L̂2⁻¹ with both delays taken out: stepped with the target for y(k + P),
    it returns u(k). ``delay`` = P; ``inverses`` the two :class:`ApproximateInverse`.

    Per-sample blocks, open loop; :meth:`slots` puts them, at rest, into a controller's
    kernel slots (``C2_*``, ``CH_*``, ``C1_*``), where the IMC's kernel steps them and
    back-calculates them to the clamped command at saturated samples
    (:func:`piezolab.control._stepping._back_calculate`).
    """

    __slots__ = ("l2_inv", "h_inv", "l1_inv", "delay", "inverses")

    def __init__(self, model: SandwichModel, h_inverse: str = "auto", u_range: tuple[float, float] = (0.0, 10.0)) -> None:
        i1, i2 = approximate_inverse(model.l1), approximate_inverse(model.l2)
        self.inverses = {"l1": i1, "l2": i2}
        self.delay = i1.delay + i2.delay
        self.l2_inv, self.l1_inv = LTIBlock(i2.b, i2.a), LTIBlock(i1.b, i1.a)
        self.h_inv = h_inverse_block(model, h_inverse, u_range)

    def reset(self) -> None:
        for block in (self.l2_inv, self.h_inv, self.l1_inv):
            block.reset()

    def step(self, target: float) -> float:
        return self.l1_inv.step(self.h_inv.step(self.l2_inv.step(target)))

    @property
    def dropped_zeros(self) -> tuple[complex, ...]:
        """The zeros of L̂2 and L̂1 that the inverses drop (L̂2's first)."""
        return self.inverses["l2"].dropped_zeros + self.inverses["l1"].dropped_zeros

    def shaped_reference(self, reference, mode: str) -> np.ndarray:
        """The stored reference as the preview reads it: ``mode`` "zpetc" multiplies it by the
        adjoint of every dropped zero (:func:`zero_phase_reference`), "gain" leaves it as XT's
        eq. 28 does.

        For L̂2's zeros this is exact: L̂2⁻¹ comes first in G_c and is linear. L̂1's sit behind
        Ĥ⁻¹, and the factor is applied to the reference before it, which is exact where Ĥ is
        locally linear and a first-order correction elsewhere (measured on the plant zoo:
        the 100 Hz raster of the lightly damped member 0.063 → 0.015 µm with them, beside L̂2's).
        """
        reference = np.asarray(reference, dtype=np.float64)
        return zero_phase_reference(reference, self.dropped_zeros) if mode == "zpetc" else reference.copy()

    def slots(self, floats: list[np.ndarray], ints: list[np.ndarray]) -> int:
        """G_c's coefficients and state (and room for their saved copies) into a controller's slots; returns Ĥ⁻¹'s kind."""
        S.lti_slots(self.l2_inv, floats, S.C2_B, S.C2_A, S.C2_Z, S.C2_ZS)
        S.lti_slots(self.l1_inv, floats, S.C1_B, S.C1_A, S.C1_Z, S.C1_ZS)
        kind, p, state, lay = S.flat_hysteresis(self.h_inv)
        floats[S.CH_P], floats[S.CH_S], floats[S.CH_SS], ints[S.CH_L] = p, state, np.zeros_like(state), lay
        return kind


@register_controller("imc")
class IMCController(PreviewReference):
    """XT's IMC on one axis; see the module docstring.

    ``model``: a :class:`SandwichModel` (or its JSON) with Ĥ⁻¹. ``a_f``, ``n``: F.
    ``form``: "two_dof" (default) or "one_dof" (Fig. 4). ``preview``: "delay" or samples.
    ``reference``: the whole reference (µm) for the preview; sample k of it is used at
    the k-th :meth:`step` after :meth:`reset` or :meth:`start_reference`.
    ``dropped_zeros``: "zpetc" (default) shapes the stored reference so that the zeros the
    inverses drop cost no phase (:meth:`InverseChain.shaped_reference`); "gain" is XT's
    eq. 28 as printed (their static gain only). ``h_inverse``: G_c's Ĥ⁻¹, "auto" (default),
    "model" or "solve" (:func:`h_inverse_block`).
    """

    _preview_name = "imc"
    NAN_MESSAGE = "imc: the inverse model returned NaN"

    def __init__(self, model, *, a_f: float = 0.355, n: int = 1, form: str = "two_dof", preview="delay",
                 reference=None, filter_start: str = "steady", dropped_zeros: str = "zpetc",
                 h_inverse: str = "auto", u_min: float = 0.0, u_max: float = 10.0) -> None:
        self.model = as_sandwich_model(model)
        self.dropped_zeros = check_dropped_zeros("imc", dropped_zeros)
        self.h_inverse = check_h_inverse("imc", h_inverse)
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
        f = LTIBlock(b, a)
        floats, ints = S.empty_slots()
        S.lti_slots(f, floats, S.F_B, S.F_A, S.F_Z)
        h_kind = ModelChain(self.model).slots(floats, ints)
        gc = InverseChain(self.model, self.h_inverse, (self.u_min, self.u_max))
        h_inv_kind = gc.slots(floats, ints)
        self._set_preview(preview, gc.delay, reference)
        self._two_dof = form == "two_dof"
        floats[S.REF] = (gc.shaped_reference(self.reference, self.dropped_zeros) if self.reference is not None
                         else np.zeros(1))
        # λ: the saturation deficit recovers at F's own pole (the governor, module docstring).
        floats[S.CFG] = np.array([self.u_min, self.u_max, f.static_gain, self.a_f])
        floats[S.ST] = np.zeros(7)  # [y_p, d_m, s2, s1, D(k−1), D(k−2), last target]
        ints[S.I_CFG] = np.array([self.preview_samples, int(self._two_dof), h_kind, h_inv_kind], dtype=np.int64)
        tracking, k, has_reference = self._preview_state()
        first = int(self.filter_start == "steady")  # IST_FLAG: F starts in steady state at its first input
        ints[S.I_ST] = np.array([first, tracking, k, 0, has_reference, S.FAULT_NONE], dtype=np.int64)
        # The whole state lives here, stepped by the kernel the compiled loops run (_stepping._imc_step).
        self._kernel = S.KernelState(S.IMC, "imc", self.NAN_MESSAGE, floats, ints)
        self._st, self._ist = self._kernel.float_slot(S.ST), self._kernel.int_slot(S.I_ST)

    # ------------------------------------------------------------------ modes

    def reset(self) -> None:
        """Rest: model, inverse and filter at 0; following the reference from its sample 0 (if any)."""
        self._kernel.reset()

    @property
    def saturated(self) -> int:
        """The clamped samples since the last reset."""
        return int(self._ist[S.IST_SATURATED])

    @property
    def last_d_m(self) -> float:
        """d_m(k) = y(k) − y_p(k) at the last step (µm)."""
        return float(self._st[1])

    @property
    def _yp(self) -> float:
        return float(self._st[0])

    # ------------------------------------------------------------------ running

    def step(self, y: float, r: float) -> float:
        """u(k) (:func:`piezolab.control._stepping._imc_step`); a fault (non-finite y or r, NaN from G_c) raises
        FloatingPointError (the Controller protocol)."""
        return self._kernel.step(y, r)

    # ------------------------------------------------------------------ JSON

    def to_json(self) -> dict[str, Any]:
        return {"type": "imc", "model": self.model.to_json(), "a_f": self.a_f, "n": self.n, "form": self.form,
                "preview": self.preview, "preview_samples": self.preview_samples, "delay": self.delay,
                "reference": None if self.reference is None else self.reference.tolist(),
                "filter_start": self.filter_start, "dropped_zeros": self.dropped_zeros,
                "h_inverse": self.h_inverse, "u_min": self.u_min, "u_max": self.u_max}

    @classmethod
    def from_json(cls, data: dict[str, Any]) -> "IMCController":
        return from_json_checked(cls, data, "imc", _FIELDS, derived=("preview_samples", "delay"))
