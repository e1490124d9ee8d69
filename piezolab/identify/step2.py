"""Identification step 2 and the whole sandwich procedure (XT §3.3 eq. 21–25, §4.1; beyond XT).

Reconstruction of the hysteresis's unmeasurable input and output from the step-1 linear
parts (XT eq. 22–23):

.. math::

    \\hat w_1 = \\hat L_1(u_2),\\qquad
    \\hat w_2(k) = \\Bigl[\\frac{A_2(z)}{B_2'(z)}\\, y\\Bigr](k + q_2 + 1)

with B2' = L̂2's numerator from b21 on (b21 = 1). When B2' has zeros outside the unit
circle the outside factor is inverted anticausally (backwards in time), which is exact
offline. Noise: the measured y carries 2 nm white noise; A2/B2' passes it with the gain
:func:`inverse_noise_gain` (‖A2/B2'‖₂; 1.14 for ``xt-stage``'s L2, so ŵ2 has ~2.3 nm RMS
noise). ŵ2 is **not** low-pass filtered: the pulses' responses reach the kHz range, a
filter would bias ŵ2 there, and the noise only matters for step 2's start — the
refinement (:mod:`piezolab.identify.refine`) fits y itself, with no inversion.

:func:`fit_sandwich` runs the whole procedure: step 1 (or takes its result), step 2 for
every family (:mod:`piezolab.identify.hysteresis_fit`), the joint refinement, the choice
of the family by the error on a held-out record, and Ĥ⁻¹ (of the chosen family by
default). How it differs from XT, and why (figures: ``xt-stage`` X, seed 0):

* **Refinement** of L̂1, Ĥ, L̂2 together on all identification records (XT stops after
  step 2). The degenerated record alone fits to the noise floor with wrong linear parts
  (RGIA's L̂1 makes ŵ1 77 % off); on them the two-step Bouc–Wen sandwich misses
  validation by 7.6 µm at most, the refined one by 8.8 nm (the noise floor).
* **Several linear starts.** Started from the step-1 linear parts, the refinement falls into
  a local minimum on ``xt-stage`` (a pole of L̂2 cancelled by its zero); a neutral start
  (poles at 0.5 and 0, gain from step 1) does not. The parametric families (Bouc–Wen,
  generalised PI) are refined from both starts and the lower held-out error wins;
  the network starts from the best refined linear parts found (its step 2 reconstructs
  with them): training it twice would take most of the time budget.
* **Identification records**: the degenerated record, the paper's sweep and any ``extra``
  records (:func:`identification_signals` proposes the paper's sweep with ±10 V pulses:
  the paper's sweep alone never moves ŵ1 the way the validation pulses do). Every family
  gets the same records. With the paper's sweep only the Bouc–Wen sandwich still meets
  the targets (18.8 nm with pulses, 8.4 nm without) but the network (6.1 µm) and the
  generalised PI (17.6 µm) do not generalise to the pulses; with the pulse sweep they reach
  0.79 µm and 1.6 µm.
* **Held-out record** for the choice: ``heldout`` (u, y) — never the validation record;
  :func:`identification_signals` proposes a different chirp with pulses at other
  positions. Without it the last quarter of the sweep is held out (everything is fitted on
  the first three quarters; the free run over the whole sweep is scored on the rest).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any, Sequence

import numpy as np
from scipy.signal import lfilter

from piezolab.identify.hysteresis_fit import _single_blas, fit_inverse
from piezolab.identify.registry import FAMILIES  # the one list of families
from piezolab.identify.separable import PREISACH_LEVELS, SEPARABLE_OPERATORS, preisach_projection, separable_sandwich
from piezolab.identify.refine import refine_sandwich, sandwich_rms
from piezolab.identify.structure import PARSIMONY, LinearStructure
from piezolab.models.lti import LTIModel
from piezolab.models.sandwich import SandwichModel

__all__ = ["FAMILIES", "REFINE_EPOCHS", "FamilyResult", "SandwichFit", "checked_choices", "fit_sandwich", "identification_signals",
           "inverse_noise_gain", "reconstruct", "reconstruct_w1", "reconstruct_w2", "sandwich_rms"]

_PARAMETRIC = ("bw", "gpi")  # cheap enough for several linear starts
REFINE_EPOCHS = {"bw": 150, "gpi": 30, "nn": 20, "preisach": 0}  # LM epochs; the network overfits with more (refine.py);
# the discretised Preisach is projected, not refined (fit_sandwich's preisach_projected)


# --------------------------------------------------------------------------- reconstruction (eq. 22–23)


def reconstruct_w1(l1: LTIModel, u) -> np.ndarray:
    """ŵ1 = L̂1(u) from rest (eq. 22)."""
    return l1.simulate(np.asarray(u, dtype=np.float64))


def _split_numerator(l2: LTIModel) -> tuple[int, np.ndarray]:
    b = np.asarray(l2.b, dtype=np.float64)
    nz = np.flatnonzero(b)
    if not len(nz):
        raise ValueError("L2: the numerator is all zero")
    return int(nz[0]), b[nz[0]:]


def inverse_noise_gain(l2: LTIModel, n: int = 4096) -> float:
    """RMS gain of ŵ2's reconstruction for white noise on y: ‖A2/B2'‖₂ (from its impulse response,
    two-sided when B2' has zeros outside the unit circle)."""
    impulse = np.zeros(n)
    impulse[n // 2] = 1.0
    return float(np.sqrt(np.sum(_invert(l2, impulse) ** 2)))


def _invert(l2: LTIModel, y: np.ndarray) -> np.ndarray:
    """(A2/B2') y; the factor of B2' with zeros outside the unit circle is run backwards in time."""
    _, bp = _split_numerator(l2)
    a = np.asarray(l2.a, dtype=np.float64)
    zeros = np.roots(bp) if len(bp) > 1 else np.empty(0)
    outside = np.abs(zeros) >= 1.0
    if not np.any(outside):
        return lfilter(a, bp, y)
    b_in = np.real(np.poly(zeros[~outside])) * bp[0]
    b_out = np.real(np.poly(zeros[outside]))  # 1 + β1 z⁻¹ + … + βp z⁻ᵖ, roots outside
    p = len(b_out) - 1
    v = lfilter(a, b_in, y)
    # Σ βj w(k−j) = v(k), solved from the end of the record (w = 0 after it): reversed in
    # time this is a stable recursion, βp W(s) + … + β0 W(s−p) = V(s−p).
    return lfilter(np.r_[np.zeros(p), 1.0], b_out[::-1], v[::-1])[::-1]


def reconstruct_w2(l2: LTIModel, y) -> np.ndarray:
    """ŵ2 = L̂2⁻¹(y) (eq. 23): n − d samples for a record of n, d = q2 + 1 = L̂2's delay.

    ŵ2(k) needs y(k + d), so the last d samples of the record have no ŵ2.
    """
    d, _ = _split_numerator(l2)
    return _invert(l2, np.asarray(y, dtype=np.float64))[d:]


def reconstruct(l1: LTIModel, l2: LTIModel, u, y) -> tuple[np.ndarray, np.ndarray]:
    """(ŵ1, ŵ2) of one record, aligned and trimmed to the samples where both exist."""
    w2 = reconstruct_w2(l2, y)
    return reconstruct_w1(l1, u)[: len(w2)], w2


# --------------------------------------------------------------------------- excitation


# The records the procedure proposes, as (signal type, parameters) for piezolab.signals.design:
# the one definition (the backend's identification runs play these by default, backend/runs/plan.py).
PULSE_SWEEP_PULSES = 20
_SWEEP = {"A": 3.0, "f": 800.0, "alpha": 0.0003, "beta": 0.0006, "offset": 1.1, "n_samples": 4000}
PROPOSED_SIGNALS: dict[str, tuple[str, dict[str, Any]]] = {
    "degenerated": ("degenerated", {}),
    "swept_sine": ("swept_sine", {}),
    "pulse_sweep": ("xt_validation", {**_SWEEP, "n_pulses": PULSE_SWEEP_PULSES, "seed": 1}),
    "heldout": ("xt_validation", {"A": 2.8, "f": 500.0, "alpha": 0.0004, "beta": 0.0004, "offset": 1.3,
                                  "n_samples": 3000, "n_pulses": 6, "seed": 2}),
}


def identification_signals(fs: float = 30000.0) -> dict[str, np.ndarray]:
    """The records this module's procedure is meant for (commands in V; run them from rest),
    designed from :data:`PROPOSED_SIGNALS`.

    - ``degenerated``: step 1's record (XT eq. 5–6, defaults);
    - ``swept_sine``: the paper's sweep u2 (eq. 21: 3 V, 800 Hz, 4000 samples);
    - ``pulse_sweep``: the same sweep plus :data:`PULSE_SWEEP_PULSES` pulses of ±10 V, 3 samples
      (seed 1) — the extra identification record: it moves ŵ1 in steps and to levels the
      validation pulses reach and the plain sweep does not, and shows L̂1's fast response.
      (Probes, 2026-12-18, with the plays' memory at rest fitted: more pulses lower the
      zoo's errors with pulses — zoo-pi-asym 0.78 µm at 10, 0.29 at 40 — but at 40 the
      refined L̂1 of ``xt-stage`` moved off the plant's, ŵ1 1.4 % off on its validation
      record against 0.06 % at 10 and 0.11 % at 20; 20 is the most that keeps it within
      the 0.2 % a unit test pins. At 20, with the curved start below: zoo-pi-asym 0.18);
    - ``heldout``: for choosing the family, a different chirp (2.8 V, 500 Hz, decays 4e−4,
      offset 1.3 V, 3000 samples) with 6 pulses at seed 2 — not the validation signal.
    """
    from piezolab.signals import design

    return {name: design(kind, params, fs).samples for name, (kind, params) in PROPOSED_SIGNALS.items()}


# --------------------------------------------------------------------------- the procedure


@dataclass
class FamilyResult:
    """One family through step 2, refinement and inverse."""

    family: str
    model: SandwichModel  # refined, with h_inverse
    two_step: SandwichModel  # step 1 + step 2, before refinement (from the linear start used)
    estimator: Any  # the fitted step-2 estimator
    heldout_max: float
    heldout_rms: float
    identification_rms: float
    start: str  # which linear start the refined model came from
    seconds: dict[str, float] = field(default_factory=dict)
    starts: dict[str, float] = field(default_factory=dict)  # identification RMS per start tried
    structure: LinearStructure | None = None  # the linear structure it was refined at


@dataclass
class SandwichFit:
    model: SandwichModel  # the chosen family's refined model
    family: str
    families: dict[str, FamilyResult]
    l1_step1: LTIModel | None
    l2_step1: LTIModel | None
    heldout: str  # "record" or "sweep tail"
    select_by: str
    timings: dict[str, float] = field(default_factory=dict)
    structure: LinearStructure | None = None
    structures: list[dict[str, Any]] = field(default_factory=list)  # every candidate with its held-out error
    failed: dict[str, str] = field(default_factory=dict)  # family → why it was dropped
    offset_start: float = 0.0
    input_range: tuple[float, float] | None = None  # (lowest, highest) command of the identification records, V

    def summary(self) -> dict[str, Any]:
        return {name: {"heldout_max": r.heldout_max, "heldout_rms": r.heldout_rms,
                       "identification_rms": r.identification_rms, "start": r.start, "seconds": r.seconds}
                for name, r in self.families.items()}

    def selection(self) -> dict[str, Any]:
        """What was chosen and from what: written into the model's provenance (JSON-safe:
        a non-finite error is written as None)."""
        return _json_safe({
            "family": self.family, "select_by": self.select_by, "heldout": self.heldout,
            "structure": self.structure.to_json() if self.structure else None,
            "structure_label": self.structure.label() if self.structure else None,
            "structures": self.structures,
            "families": {name: {"heldout_max_err_um": r.heldout_max, "heldout_rms_err_um": r.heldout_rms,
                                "identification_rms_um": r.identification_rms, "start": r.start,
                                "structure_label": r.structure.label() if r.structure else None}
                         for name, r in self.families.items()},
            "failed": dict(self.failed),
            "offset_um": float(self.model.offset), "offset_start_um": float(self.offset_start),
            # where the records put the model to the test: outside it the model extrapolates
            "input_range_v": list(self.input_range) if self.input_range else None,
        })


def _json_safe(value):
    if isinstance(value, dict):
        return {k: _json_safe(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_json_safe(v) for v in value]
    if isinstance(value, float) and not np.isfinite(value):
        return None
    return value


def _stabilised(model: LTIModel, radius: float = 0.98) -> LTIModel:
    """Poles outside ``radius`` reflected inside (1/p̄, then clipped): a usable start."""
    a = np.asarray(model.a, dtype=np.float64)
    if len(a) <= 1:
        return model
    poles = np.roots(a)
    big = np.abs(poles) >= radius
    if not np.any(big):
        return model
    poles = np.where(big, poles / np.abs(poles) ** 2, poles)
    poles = np.where(np.abs(poles) >= radius, poles / np.abs(poles) * radius, poles)
    return LTIModel(model.b, tuple(map(float, np.real(np.poly(poles)))))


def _step1_models(step1, u, y, structure: LinearStructure | None) -> tuple[LTIModel, LTIModel]:
    if step1 is None:
        import warnings

        from piezolab.identify.step1 import DegenerateSandwichRGIA

        orders = {} if structure is None else {"n1a": structure.n1a, "n1b": structure.n1b, "q1": structure.q1,
                                               "n2a": structure.n2a, "n2b": structure.n2b, "q2": structure.q2}
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            step1 = DegenerateSandwichRGIA(**orders).fit(u, y)
    if hasattr(step1, "l1_"):
        return step1.l1_, step1.l2_
    l1, l2 = step1
    return l1, l2


def _errors(model: SandwichModel, u, y, tail_from: int = 0) -> tuple[float, float]:
    e = (np.asarray(y) - model.simulate(u))[tail_from:]
    if not np.all(np.isfinite(e)):
        return float("inf"), float("inf")
    return float(np.max(np.abs(e))), float(np.sqrt(np.mean(e * e)))


def _step2(name: str, settings: dict, l1: LTIModel, l2: LTIModel, records, offset: float = 0.0
           ) -> tuple[Any, SandwichModel]:
    """Step 2 of one family on (ŵ1, ŵ2) reconstructed with (L̂1, L̂2), the offset taken off y first."""
    pairs = [reconstruct(l1, l2, u, np.asarray(y) - offset) for u, y in records]
    est = FAMILIES[name](**({"inverse": False} if name == "nn" else {}), **settings)
    est.fit([p[0] for p in pairs], [p[1] for p in pairs])
    return est, SandwichModel(l1, est.model_, l2, offset=offset)


def _static_slope(records, offset: float) -> float:
    u = np.concatenate([np.asarray(u, dtype=np.float64) for u, _ in records])
    y = np.concatenate([np.asarray(y, dtype=np.float64) for _, y in records]) - offset
    slope = float(u @ y) / max(float(u @ u), 1e-300)
    return slope if np.isfinite(slope) and slope > 0 else 1.0


def _without_negligible_lead(model: SandwichModel) -> SandwichModel:
    """The model with L̂1's leading numerator terms below :data:`LEAD_TRIM` of its largest set to 0
    (so its delay grows by as many samples); the model itself when there are none."""
    b = np.asarray(model.l1.b, dtype=np.float64).copy()
    big = float(np.max(np.abs(b))) if len(b) else 0.0
    if big <= 0.0:
        return model
    first = int(np.flatnonzero(b)[0])
    k = first
    while k < len(b) - 1 and abs(b[k]) < LEAD_TRIM * big:
        b[k] = 0.0
        k += 1
    if k == first:
        return model
    return model.with_parts(l1=LTIModel(tuple(map(float, b)), model.l1.a))


def _failure(error: Exception) -> str:
    return f"{type(error).__name__}: {error}"


# The families every candidate structure is scored with (the lower held-out error counts): the
# cheap parametric ones, with fewer epochs than their final refinement.
STRUCTURE_FAMILIES = ("gpi", "bw")
STRUCTURE_EPOCHS = {"gpi": 10, "bw": 25}
LEAD_TRIM = 0.02  # an L̂1 numerator's leading terms below this share of its largest are taken out
TRIM_EPOCHS = 10  # refinement epochs after such a term is taken out
FINE_OPERATORS = 48  # plays of the projection at the chosen structure (see fit_sandwich)
SEPARABLE_NFEV = 20  # evaluations of the projection's search per candidate structure
MAX_STRUCTURES = 10  # candidates the greedy search may score (its time is most of the procedure's)


@_single_blas
def checked_choices(family: str, select_by: str, inverse: str, structure):
    """:func:`fit_sandwich`'s choices checked (a ValueError naming the setting); returns the structure
    (a dict made a :class:`~piezolab.identify.structure.LinearStructure`)."""
    if family != "auto" and family not in FAMILIES:
        raise ValueError(f"family: must be 'auto' or one of {sorted(FAMILIES)}, got {family!r}")
    if select_by not in ("max", "rms"):
        raise ValueError(f"select_by: must be 'max' or 'rms', got {select_by!r}")
    if inverse not in ("all", "selected", "none"):
        raise ValueError(f"inverse: must be 'all', 'selected' or 'none', got {inverse!r}")
    if isinstance(structure, dict):
        try:
            structure = LinearStructure(**structure)
        except TypeError as error:
            raise ValueError(f"structure: {error}") from None
    if not (structure == "auto" or isinstance(structure, LinearStructure)):
        raise ValueError(f"structure: must be 'auto' or a LinearStructure, got {structure!r}")
    return structure


def fit_sandwich(u_degenerate, y_degenerate, u_sweep, y_sweep, *, heldout: tuple | None = None,
                 extra: Sequence[tuple] = (), family: str = "auto", step1=None,
                 family_settings: dict[str, dict] | None = None, select_by: str = "max",
                 refine_epochs: dict[str, int] | None = None, inverse: str = "selected",
                 fixed_l1: LTIModel | None = None, structure: LinearStructure | dict | str = "auto",
                 fit_offset: bool = True) -> SandwichFit:
    """Identify the sandwich: structure → step 1 → step 2 per family → refinement → choice → Ĥ⁻¹.

    ``u_*`` are applied commands (V), ``y_*`` measured outputs (µm), each record from rest.
    ``structure``: "auto" chooses the delay and the orders of L̂1, L̂2 from the data
    (:mod:`piezolab.identify.structure`: every candidate of the grid refined with the
    generalised PI family and scored on the held-out record); or a
    :class:`~piezolab.identify.structure.LinearStructure` (or its dict) to impose one.
    ``step1``: a fitted step-1 estimator (``l1_``, ``l2_``), a pair (L̂1, L̂2), or None to
    run :class:`~piezolab.identify.step1.DegenerateSandwichRGIA` on the degenerated record
    at the chosen orders (one of the refinement's linear starts).
    ``family``: "auto" (every family of :data:`FAMILIES`, the lowest held-out error wins,
    ``select_by`` "max" or "rms") or one of them. A family that fails is dropped, with its
    reason in ``failed``; the fit fails only when all do. ``family_settings`` maps a family
    to its estimator's settings; ``refine_epochs`` overrides :data:`REFINE_EPOCHS`.
    ``inverse``: Ĥ⁻¹ for "all" families, the "selected" one or "none".
    ``fixed_l1``: hold L̂1 at this model through step 2 and the refinement (its gain too,
    so Ĥ's slope is free): ``LTIModel((1.0,))`` gives the Hammerstein model of XT 5.1.
    ``fit_offset``: estimate the sensor offset c (ŷ = L̂2 Ĥ L̂1 u + c) from the records.
    """
    from piezolab.identify.structure import (LinearStructure, estimate_delay, grown, neutral_parts,
                                             rest_offset, smallest_structures)

    structure = checked_choices(family, select_by, inverse, structure)
    settings = family_settings or {}
    epochs = {**REFINE_EPOCHS, **(refine_epochs or {})}
    t0 = time.perf_counter()
    timings: dict[str, float] = {}

    u_sweep, y_sweep = np.asarray(u_sweep, dtype=np.float64), np.asarray(y_sweep, dtype=np.float64)
    if heldout is None:
        cut = (3 * len(u_sweep)) // 4
        held = (u_sweep, y_sweep, cut)
        sweep_fit = (u_sweep[:cut], y_sweep[:cut])
        held_name = "sweep tail"
    else:
        held = (np.asarray(heldout[0], dtype=np.float64), np.asarray(heldout[1], dtype=np.float64), 0)
        sweep_fit = (u_sweep, y_sweep)
        held_name = "record"
    degenerate = None
    if u_degenerate is not None:
        degenerate = (np.asarray(u_degenerate, dtype=np.float64), np.asarray(y_degenerate, dtype=np.float64))
    records = [*([degenerate] if degenerate is not None else []), sweep_fit,
               *[(np.asarray(u, dtype=np.float64), np.asarray(y, dtype=np.float64)) for u, y in extra]]
    offset = rest_offset([*records, held[:2]]) if fit_offset else 0.0
    slope = _static_slope(records, offset)

    def projected(candidate: LinearStructure, l1: LTIModel, l2: LTIModel, max_nfev: int,
                  n_operators: int = SEPARABLE_OPERATORS, curve: bool = False):
        """The generalised PI by variable projection (weights exact for each linear part tried)."""
        t = time.perf_counter()
        model = separable_sandwich(records, candidate, (l1, l2), max_nfev=max_nfev, fixed_l1=fixed_l1,
                                   n_operators=n_operators, curve=curve)
        rms = float(model.fitted_on["separable_rms"])
        return (rms, None, model, model, {"step2": time.perf_counter() - t, "refine": 0.0})

    def refined(name: str, start: str, l1: LTIModel, l2: LTIModel, max_epochs: int):
        if name == "preisach":
            return preisach_projected(l1, l2)
        t = time.perf_counter()
        est, two_step = _step2(name, settings.get(name, {}), l1, l2, records, offset)
        t_step2 = time.perf_counter() - t
        model = refine_sandwich(two_step.with_parts(fitted_on={"start": start}), records, max_epochs=max_epochs,
                                hold_l1_gain=True if fixed_l1 is not None else None, fit_offset=fit_offset,
                                hold_l1=fixed_l1 is not None)
        return (float(model.fitted_on["rms_after"]), est, two_step, model,
                {"step2": t_step2, "refine": time.perf_counter() - t - t_step2})

    def preisach_projected(l1: LTIModel, l2: LTIModel):
        """The discretised Preisach family at (L̂1, L̂2): weights by projection on the output
        (:func:`~piezolab.identify.separable.preisach_projection`), not refined by LM (its hundreds
        of weights follow the identification records' noise and raise the held-out error), the
        grid size chosen on the held-out record among :data:`PREISACH_LEVELS` (or as set)."""
        t = time.perf_counter()
        own = dict(settings.get("preisach", {}))
        unknown = sorted(set(own) - {"n_levels", "ridge", "min_linear"})
        if unknown:
            raise ValueError(f"family_settings.preisach: unknown setting {unknown[0]!r}")
        FAMILIES["preisach"](**own)._validate()
        sizes = (own.pop("n_levels"),) if "n_levels" in own else PREISACH_LEVELS
        best = None
        for n_levels in sizes:
            model = preisach_projection(records, l1, l2, n_levels=n_levels, fit_offset=fit_offset, offset=offset,
                                        **own)
            hmax, hrms = _errors(model, held[0], held[1], held[2])
            if best is None or (hmax, hrms) < best[0]:
                best = ((hmax, hrms), model)
        model = best[1]
        rms = sandwich_rms(model, records)
        model = model.with_parts(fitted_on={**model.fitted_on, "rms_after": rms, "grid_sizes_tried": list(sizes)})
        return (rms, None, model, model, {"step2": time.perf_counter() - t, "refine": 0.0})

    # -- the linear structure, chosen on the held-out record
    structures: list[dict[str, Any]] = []
    by_structure: dict[LinearStructure, dict[str, tuple]] = {}
    scored: dict[LinearStructure, float] = {}

    def neutral_start(candidate: LinearStructure) -> tuple[LTIModel, LTIModel]:
        """The neutral parts at ``candidate``, L̂1 scaled to the records' static slope (or held)."""
        l1, l2 = neutral_parts(candidate)
        return (fixed_l1 if fixed_l1 is not None else LTIModel(
            tuple(v * slope / max(l2.dc_gain, 1e-12) / max(l1.dc_gain, 1e-12) for v in l1.b), l1.a)), l2

    def score(candidate: LinearStructure) -> float:
        if candidate in scored:
            return scored[candidate]
        l1, l2 = neutral_start(candidate)
        entry = {"structure": candidate.to_json(), "label": candidate.label(), "families": {}}
        fits: dict[str, tuple] = {}
        for name in STRUCTURE_FAMILIES:
            try:
                if name == "gpi":
                    result = projected(candidate, l1, l2, SEPARABLE_NFEV)
                else:
                    result = refined(name, "neutral", l1, l2, STRUCTURE_EPOCHS[name])
                hmax, hrms = _errors(result[3], held[0], held[1], held[2])
            except Exception as error:  # noqa: BLE001 - a family that cannot fit this candidate is noted
                entry["families"][name] = {"failed": _failure(error)}
                continue
            fits[name] = result
            entry["families"][name] = {"heldout_max_err_um": hmax, "heldout_rms_err_um": hrms,
                                       "identification_rms_um": result[0]}
        rms = [f["heldout_rms_err_um"] for f in entry["families"].values() if "heldout_rms_err_um" in f]
        scored[candidate] = min(rms) if rms else float("inf")
        entry["heldout_rms_err_um"] = scored[candidate]
        structures.append(entry)
        by_structure[candidate] = fits
        return scored[candidate]

    if structure == "auto":
        delay = estimate_delay(records)

        # Greedy searches, one from each smallest physical structure: the best neighbour (one
        # more pole in L̂1 or L̂2, a sample more or less of delay) while it lowers the held-out RMS
        # error by more than PARSIMONY, at most MAX_STRUCTURES candidates scored per search.
        ends: list[tuple[float, LinearStructure]] = []
        for current in smallest_structures(delay, fixed_l1=fixed_l1 is not None,
                                           l1_delay=fixed_l1.delay if fixed_l1 is not None else 0):
            best, seen = score(current), {current}
            while True:
                options = []
                for candidate in grown(current, fixed_l1=fixed_l1 is not None):
                    if candidate in seen or len(seen) < MAX_STRUCTURES:
                        seen.add(candidate)
                        options.append((score(candidate), candidate))
                if not options:
                    break
                value, candidate = min(options, key=lambda o: o[0])
                if not value < (1.0 - PARSIMONY) * best:
                    break
                current, best = candidate, value
            ends.append((best, current))
        ends = [end for end in ends if np.isfinite(end[0])]
        if not ends:
            raise ValueError("structure: no candidate linear structure could be fitted: " + "; ".join(
                f"{e['label']}: {e['families']}" for e in structures))
        # The better end goes on to the full refinement, and so does any other end within
        # PARSIMONY of it: the searches' own tolerance, below which the cheap scores cannot
        # tell two structures apart (probe on 7 members, 2026-12-18: where the ends differed
        # by more, the better-scored end also gave the better refined model, every time).
        best_end = min(value for value, _ in ends)
        finalists = [end for value, end in sorted(ends, key=lambda e: e[0]) if value <= best_end / (1.0 - PARSIMONY)]
    else:
        # A structure given by hand gets the cheap fits a searched one gets: their refined linear
        # parts (the generalised PI's projection above all) are the refinement's best starts.
        score(structure)
        finalists = [structure]
    timings["structure"] = time.perf_counter() - t0

    # -- step 1, step 2 per family and the refinement, at each finalist structure
    names = list(FAMILIES) if family == "auto" else [family]

    def families_at(structure: LinearStructure):
        """Every family refined at one linear structure, from its starts: (results, failed, L̂1, L̂2 of step 1)."""
        l1_s1 = l2_s1 = None
        step1_failure = None
        starts: dict[str, tuple[LTIModel, LTIModel]] = {}
        if fixed_l1 is None and step1 is None and degenerate is not None and structure.q1 < 0:
            # XT's step 1 writes L̂1 with at least one sample of delay (eq. 5–6's regressors start at
            # u(k − q1 − 1), q1 ≥ 0); a stage whose whole delay is one sample has none left for L̂1.
            step1_failure = (f"not run: XT's step 1 needs q1 >= 0 (a sample of delay in L1) and the structure "
                             f"chosen from the data has q1 = {structure.q1}; the refinement starts from the others")
        elif fixed_l1 is None and (step1 is not None or degenerate is not None):
            t = time.perf_counter()
            try:
                l1_s1, l2_s1 = _step1_models(step1, *(degenerate or (None, None)), structure)
                starts["step1"] = (_stabilised(l1_s1), _stabilised(l2_s1))
            except Exception as error:  # noqa: BLE001 - step 1 is a start among others
                step1_failure = _failure(error)
            timings["step1"] = timings.get("step1", 0.0) + time.perf_counter() - t
        starts["neutral"] = neutral_start(structure)
        tried: dict[str, dict[str, tuple]] = {}
        for name, result in by_structure.get(structure, {}).items():
            # the selection's own fits from the neutral start (fewer epochs: refined on from there)
            starts[f"structure ({name})"] = (result[3].l1, result[3].l2)
        if fixed_l1 is not None:
            starts = {name: (fixed_l1, l2) for name, (_, l2) in starts.items()}

        failed: dict[str, str] = {"step1": step1_failure} if step1_failure else {}

        def run(name: str, start: str, l1: LTIModel, l2: LTIModel):
            if start in tried.get(name, {}):
                return
            try:
                tried.setdefault(name, {})[start] = refined(name, start, l1, l2, epochs[name])
            except Exception as error:  # noqa: BLE001 - one start failing must not sink the family
                failed[f"{name}@{start}"] = _failure(error)
                if not tried[name]:
                    del tried[name]

        projected_model = by_structure.get(structure, {}).get("gpi")
        projections = {}
        if "gpi" in names and projected_model is not None:
            projections["structure (gpi)"] = projected_model
            # The structure search projects on SEPARABLE_OPERATORS plays (it scores many candidates);
            # at the chosen structure the projection is run again on FINE_OPERATORS: a play whose
            # threshold falls between two of a coarse grid's is approximated with an error of the
            # order of its weight times half the spacing (measured on PI-type zoo members: 16 plays
            # 0.088 µm, 64 plays 0.019 µm). Both are refined; the lower held-out error wins (below).
            # A third start searches the linear parts with a static output curve beside the plays
            # (separable_sandwich's ``curve``): on a stage with a curved output the plain
            # projection's parts bend to stand in for it, on others the plain one does better. In
            # a probe (2026-12-18, 40 pulses), the curve in place of the plain projection:
            # zoo-pi-asym 0.29 → 0.26 µm, zoo-offset 0.84 → 1.69. So both start the family and
            # the held-out record chooses.
            l1p, l2p = projected_model[3].l1, projected_model[3].l2
            for curve in (False, True):
                label = f"structure (gpi, {FINE_OPERATORS} plays{', curve' if curve else ''})"
                try:
                    projections[label] = projected(structure, l1p, l2p, SEPARABLE_NFEV, n_operators=FINE_OPERATORS,
                                                   curve=curve)
                except Exception as error:  # noqa: BLE001 - the coarse projection still starts the family
                    failed[f"gpi@{label}"] = _failure(error)
        for start_name, projection in projections.items():
            # the projection's generalised PI, refined on (its weights and linear parts are the start)
            try:
                t = time.perf_counter()
                model = refine_sandwich(projection[3].with_parts(fitted_on={"start": "separable"}), records,
                                        max_epochs=epochs["gpi"], fit_offset=fit_offset,
                                        hold_l1_gain=True if fixed_l1 is not None else None,
                                        hold_l1=fixed_l1 is not None)
                tried.setdefault("gpi", {})[start_name] = (
                    float(model.fitted_on["rms_after"]), None, projection[3], model,
                    {"step2": projection[4]["step2"], "refine": time.perf_counter() - t})
            except Exception as error:  # noqa: BLE001 - the family's other starts still run
                failed[f"gpi@{start_name}"] = _failure(error)
        for name in (n for n in names if n in _PARAMETRIC):
            for start, (l1, l2) in starts.items():
                if start.startswith("structure (") and start != f"structure ({name})":
                    continue  # another family's linear parts: the network's business, not this family's
                if start == "neutral" and f"structure ({name})" in starts:
                    continue  # the selection refined this family from the neutral start already: go on from there
                run(name, start, l1, l2)
        pinned, label = starts.get("structure", starts.get("step1", starts["neutral"])), "structure"
        if tried:  # the best refined linear parts: the network's start
            rms, best_name, best_start = min((v[0], n, s) for n, d in tried.items() for s, v in d.items())
            best_model = tried[best_name][best_start][3]
            pinned, label = (best_model.l1, best_model.l2), f"pinned by {best_name}"
        for name in (n for n in names if n not in _PARAMETRIC):
            run(name, label, *pinned)

        def heldout_key(entry) -> tuple[float, float]:
            hmax, hrms = _errors(entry[3], held[0], held[1], held[2])
            return (hmax, hrms) if select_by == "max" else (hrms, hmax)

        results: dict[str, FamilyResult] = {}
        for name in names:
            if name not in tried:
                failed.setdefault(name, "; ".join(v for k, v in failed.items() if k.startswith(f"{name}@")) or "no start")
                continue
            # The family's start (and so its size: the 16- or 48-play projection) is chosen on the
            # held-out record like the family itself, not on the identification error, which the
            # larger start always lowers (zoo-bw-asym: the 48-play start fitted the records better
            # and missed validation by 3.57 µm where the 16-play one missed by 1.84).
            rms, est, two_step, refined_model, secs = min(tried[name].values(), key=heldout_key)
            start = next(s for s, v in tried[name].items() if v[3] is refined_model)
            trimmed = _without_negligible_lead(refined_model)
            if trimmed is not refined_model:
                # A spare leading term (room for a delay estimated early) that the fit left near 0 is
                # taken out, so the model's delay is the stage's: an inverse (IMC, feedforward) of an
                # L̂1 whose first coefficient is ~0 has a zero far outside the unit circle.
                if name == "preisach":  # projected again at the trimmed L̂1 (this family is not LM-refined)
                    refined_model = preisach_projected(trimmed.l1, trimmed.l2)[3]
                else:
                    refined_model = refine_sandwich(trimmed, records, max_epochs=TRIM_EPOCHS, fit_offset=fit_offset,
                                                    hold_l1_gain=True if fixed_l1 is not None else None,
                                                    hold_l1=fixed_l1 is not None)
            hmax, hrms = _errors(refined_model, held[0], held[1], held[2])
            if not np.isfinite(hmax):
                failed[name] = "its free run on the held-out record is not finite"
                continue
            secs = dict(secs)
            secs["total"] = sum(v[4]["step2"] + v[4]["refine"] for v in tried[name].values())
            results[name] = FamilyResult(name, refined_model, two_step, est, hmax, hrms, rms, start, secs,
                                         {s: v[0] for s, v in tried[name].items()}, structure)
        failed = {k: v for k, v in failed.items() if k == "step1" or "@" not in k or k.split("@")[0] not in results}
        return results, failed, l1_s1, l2_s1

    key = (lambda r: (r.heldout_max, r.heldout_rms)) if select_by == "max" else (lambda r: (r.heldout_rms, r.heldout_max))
    t_families = time.perf_counter()
    attempts = [(candidate, *families_at(candidate)) for candidate in finalists]
    results: dict[str, FamilyResult] = {}
    for _, found, *_ in attempts:
        for name, result in found.items():  # a family at its best structure, by the held-out record
            if name not in results or key(result) < key(results[name]):
                results[name] = result
    if not results:
        raise ValueError("family: every hysteresis family failed: "
                         + "; ".join(f"{k}: {v}" for _, _, dropped, _, _ in attempts for k, v in dropped.items()))
    chosen = min(results.values(), key=key).family
    structure = results[chosen].structure
    _, _, failed, l1_s1, l2_s1 = next(a for a in attempts if a[0] == structure)
    failed = {k: v for k, v in failed.items() if k == "step1" or k.split("@")[0] not in results}
    refined_labels = {candidate.label() for candidate in finalists}
    for entry in structures:
        entry["chosen"] = entry["structure"] == structure.to_json()
        entry["refined"] = entry["label"] in refined_labels
    timings["step2_refine"] = time.perf_counter() - t_families

    for name, r in results.items():
        if inverse == "all" or (inverse == "selected" and name == chosen):
            t = time.perf_counter()
            w1s = [r.model.l1.simulate(u) for u, _ in records]
            nn_settings = r.estimator._network_settings() if name == "nn" else {}
            h_inv, _ = fit_inverse(r.model.h, w1s, **nn_settings)
            r.model = r.model.with_parts(h_inverse=h_inv)
            r.seconds["inverse"] = time.perf_counter() - t
    timings["inverse"] = sum(r.seconds.get("inverse", 0.0) for r in results.values())
    timings["total"] = time.perf_counter() - t0
    commands = np.concatenate([u for u, _ in records])
    return SandwichFit(results[chosen].model, chosen, results, l1_s1, l2_s1, held_name, select_by, timings,
                       structure, structures, failed, offset, (float(commands.min()), float(commands.max())))
