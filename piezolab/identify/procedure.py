"""One entry point for every identification method: records in, model + figures out.

``identify(method, degenerate=…, sweep=…, validation=…, options=…)`` is what the
identification service runs for a job and what ``piezolab bench ident`` times. Options
are the estimator's own settings (plus ``family`` for the sandwich); unknown options
are errors naming the option.
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass, field
from typing import Any, Callable

import numpy as np

from piezolab.datasets import Dataset
from piezolab.identify.uncertainty import uncertainty
from piezolab.metrics import validation_metrics
from piezolab.models.sandwich import SandwichModel

Progress = Callable[[float, str], None]


@dataclass
class IdentificationResult:
    model: Any
    metrics: dict[str, float] | None
    report: dict[str, Any] = field(default_factory=dict)  # JSON-safe: models in it are serialised
    fit_seconds: float = 0.0


def _printable(text: str) -> str:
    """``text`` with lone surrogates (a JSON key can hold them; UTF-8 cannot) as backslash escapes:
    a message that echoes a request's key must still encode in the error reply."""
    return text.encode("utf-8", "backslashreplace").decode("utf-8")


def _estimator(cls: type, options: dict[str, Any]) -> Any:
    try:
        return cls(**options)
    except TypeError as error:
        raise ValueError(f"options: {_printable(str(error))}") from None


def _concatenated(records: list[Dataset]) -> tuple[np.ndarray, np.ndarray]:
    # Single-record estimators see the identification records end to end; the few
    # samples at each junction (a record restarting from rest) are a negligible share.
    return np.concatenate([d.u for d in records]), np.concatenate([d.y for d in records])


def _fit_arx(degenerate, sweep, heldout, extra, options, progress):
    from piezolab.identify.baselines import ARXEstimator

    return _estimator(ARXEstimator, options).fit(*_concatenated([sweep, *extra])).model_, {}


# XT 5.1's setting (200 plays, weights by RLS) and the grid the PI baseline's best is chosen from.
PI_PAPER = {"method": "rls", "n_operators": 200}
PI_GRID = {"n_operators": (10, 25, 50, 100), "threshold_fraction": (0.25, 0.5, 1.0)}


def _fit_pi(degenerate, sweep, heldout, extra, options, progress):
    """The PI baseline at its best: the paper's setting and non-negative weights (the classical
    condition for a monotone, invertible PI model) on each of :data:`PI_GRID`'s numbers of
    plays and largest thresholds (a fraction of half the input's span), every candidate
    fitted on the same records and scored on the held-out record like every other model;
    the lowest held-out max error is kept. Options (any :class:`PIEstimator` setting), or no
    held-out record, fit one model as given."""
    from piezolab.identify.baselines import PIEstimator

    u, y = _concatenated([sweep, *extra])
    if options or heldout is None:
        return _estimator(PIEstimator, options).fit(u, y).model_, {}
    half_span = 0.5 * float(np.ptp(u))
    candidates = [dict(PI_PAPER)] + [{"method": "nnls", "n_operators": n, "max_threshold": fraction * half_span}
                                     for n in PI_GRID["n_operators"] for fraction in PI_GRID["threshold_fraction"]]
    rows, best = [], None
    for i, settings in enumerate(candidates):
        progress(0.1 + 0.8 * i / len(candidates), f"PI candidate {i + 1} of {len(candidates)}: {settings}")
        model = PIEstimator(**settings).fit(u, y).model_
        scored = validation_metrics(heldout.y, model.simulate(heldout.u))
        rows.append({**settings, "heldout_max_err_um": scored.max_err_um, "heldout_rms_err_um": scored.rms_err_um})
        if best is None or scored.max_err_um < best[1]:
            best = (model, scored.max_err_um, settings)
    model, _, chosen = best
    provenance = {"method": "pi", "selection": {"chosen": chosen, "candidates": rows, "by": "heldout max error"}}
    return (dataclasses.replace(model, fitted_on={**(model.fitted_on or {}), "procedure": provenance}),
            {"selected": chosen, "candidates": rows})


# The options of the sandwich procedure (and of the Hammerstein fits, which are it with L1 held).
SANDWICH_OPTIONS = ("family", "family_settings", "select_by", "refine_epochs", "inverse", "structure", "fit_offset")
_OPTION_ESTIMATORS = {"pi": "PIEstimator", "arx": "ARXEstimator"}  # of piezolab.identify.baselines


def check_options(method: str, options: dict[str, Any]) -> None:
    """Refuse now what a fit of ``method`` would refuse in ``options`` (a ValueError naming the
    option, ``options.<name>``), without fitting: a run checks its request with it before the
    request is queued and the stage plays a record. Settings whose values only the estimator's
    ``fit`` checks (its settings table) are checked by name here."""
    if method not in METHODS:
        raise ValueError(f"method: unknown identification method {method!r}; known: {sorted(METHODS)}")
    if not isinstance(options, dict):
        raise ValueError(f"options: a JSON object is required, got {type(options).__name__}")
    if method in ("sandwich", "hammerstein", "hammerstein_delay"):
        from piezolab.identify.registry import FAMILIES
        from piezolab.identify.step2 import checked_choices

        unknown = sorted(set(options) - set(SANDWICH_OPTIONS))
        if unknown:
            raise ValueError(f"options: unknown option {_printable(repr(unknown[0]))}; known: "
                             f"{', '.join(SANDWICH_OPTIONS)}")
        try:
            checked_choices(options.get("family", "auto"), options.get("select_by", "max"),
                            options.get("inverse", "selected"), options.get("structure", "auto"))
        except (ValueError, TypeError) as error:
            raise ValueError(f"options.{_printable(str(error))}") from None
        for name in ("family_settings", "refine_epochs"):
            value = options.get(name) or {}
            if not isinstance(value, dict) or not set(value) <= set(FAMILIES):
                raise ValueError(f"options.{name}: an object keyed by family ({', '.join(FAMILIES)}) is required, "
                                 f"got {_printable(repr(value))[:200]}")
        for family, settings in (options.get("family_settings") or {}).items():
            if not isinstance(settings, dict):
                raise ValueError(f"options.family_settings.{family}: an object of settings is required")
            try:
                FAMILIES[family](**settings)
            except (TypeError, ValueError) as error:
                raise ValueError(f"options.family_settings.{family}: {_printable(str(error))}") from None
        for family, epochs in (options.get("refine_epochs") or {}).items():
            if isinstance(epochs, bool) or not isinstance(epochs, int) or epochs < 0:
                raise ValueError(f"options.refine_epochs.{family}: an integer >= 0 is required, "
                                 f"got {_printable(repr(epochs))[:200]}")
        if not isinstance(options.get("fit_offset", True), bool):
            raise ValueError(f"options.fit_offset: true or false, got {_printable(repr(options['fit_offset']))[:200]}")
        return
    if method == "second_order":
        from piezolab.identify.continuous import SecondOrderActuator

        _estimator(SecondOrderActuator, options)
        return
    if options:
        from piezolab.identify import baselines

        _estimator(getattr(baselines, _OPTION_ESTIMATORS[method]), options)


def _fit_sandwich_like(degenerate, sweep, heldout, extra, options, progress, *, fixed_l1=None,
                       method: str = "sandwich"):
    from piezolab.identify.step2 import fit_sandwich

    check_options(method, options)
    options = dict(options)
    family = options.pop("family", "auto")
    if degenerate is None:
        raise ValueError("datasets.degenerate: the sandwich procedure needs the degenerated (step-1) record")
    progress(0.1, "structure from the data, step 1 (RGIA), step 2 per family, joint refinement")
    fit = fit_sandwich(degenerate.u, degenerate.y, sweep.u, sweep.y,
                       heldout=(heldout.u, heldout.y) if heldout is not None else None,
                       extra=[(d.u, d.y) for d in extra], family=family, fixed_l1=fixed_l1, **options)
    families = {name: {"model": r.model.to_json(), "heldout_max_err_um": r.heldout_max, "heldout_rms_err_um": r.heldout_rms,
                       "identification_rms_um": r.identification_rms, "start": r.start,
                       "fit_seconds": r.seconds.get("total", 0.0) + r.seconds.get("inverse", 0.0)}
                for name, r in fit.families.items()}
    selection = fit.selection()
    report = {"family": fit.family, "families": families, "heldout": fit.heldout, "select_by": fit.select_by,
              "timings": fit.timings, "structure": selection["structure"], "structures": selection["structures"],
              "failed": selection["failed"], "offset_um": selection["offset_um"]}
    # Provenance in the model itself: what it was fitted on and with which settings.
    provenance = {"method": method, "family": fit.family, "selection": selection,
                  "options": {"family": family, **options},
                  "records": [{"name": d.name, "samples": d.n_samples, "fs": d.fs}
                              for d in (degenerate, sweep, *extra)],
                  "heldout": {"name": heldout.name, "samples": heldout.n_samples} if heldout is not None else None}
    model = fit.model.with_parts(fitted_on={**(fit.model.fitted_on or {}), "procedure": provenance})
    return model, report


def _fit_sandwich(degenerate, sweep, heldout, extra, options, progress):
    return _fit_sandwich_like(degenerate, sweep, heldout, extra, options, progress)


def _fit_hammerstein(degenerate, sweep, heldout, extra, options, progress):
    """XT 5.1's Hammerstein model: the sandwich procedure with L1 held at 1."""
    from piezolab.models.lti import LTIModel

    return _fit_sandwich_like(degenerate, sweep, heldout, extra, options, progress, fixed_l1=LTIModel((1.0,)),
                              method="hammerstein")


def _fit_hammerstein_delay(degenerate, sweep, heldout, extra, options, progress):
    """A static-gain Hammerstein model whose L1 is the identified delay, z^-(d−1) (d: the record's
    total delay, :func:`~piezolab.identify.structure.estimate_delay`): the paper's Hammerstein
    model (L1 = 1) puts every sample of delay into L2, which then has to describe a delay
    ahead of the hysteresis with dynamics behind it."""
    from piezolab.identify.structure import estimate_delay
    from piezolab.models.lti import LTIModel

    records = [(d.u, d.y) for d in (degenerate, sweep, *extra) if d is not None]
    delay = estimate_delay(records)
    return _fit_sandwich_like(degenerate, sweep, heldout, extra, options, progress,
                              fixed_l1=LTIModel((0.0,) * (delay - 1) + (1.0,)), method="hammerstein_delay")


def _fit_second_order(degenerate, sweep, heldout, extra, options, progress):
    """CC eq. 3's linear part m/T, c/T, k/T (:class:`~piezolab.identify.continuous.SecondOrderActuator`),
    and the Dahl length of what it leaves unexplained.

    The ratios are fitted on the ``sweep`` record alone, simulated from rest: the other
    records each start from rest again (a simulated stage is reset before each), which one
    free-run simulation of them end to end would not reproduce. The record it is meant for
    is the multisine of :func:`~piezolab.identify.continuous.identification_excitation`
    (5 Hz–3 kHz, 1.5–8.5 V). On a stage with friction the ratios absorb the friction's
    linear share: see :mod:`piezolab.identify.continuous` for how much.

    The friction length (:func:`~piezolab.identify.friction.fit_friction_length`, for the
    compound controller's ``"dahl"`` input) is fitted on every record but the held-out one:
    the slow one (``degenerate``: in ``cc2020-compound`` a 5 Hz sine over the input range)
    is what shows it. The model carries it only when the records explain enough of H.
    """
    from piezolab.identify.continuous import SecondOrderActuator

    estimator = _estimator(SecondOrderActuator, options)
    progress(0.2, "output-error fit of m/T, c/T, k/T")
    estimator.fit(sweep.u, sweep.y, fs=sweep.fs)
    progress(0.7, "Dahl length of the friction the linear part leaves")
    records = [r for r in (degenerate, sweep, *extra) if r is not None]
    try:
        estimator.fit_friction([(r.u, r.y) for r in records], fs=sweep.fs)
        friction = estimator.friction_fit_.to_dict()
    except ValueError as error:  # every record too short: the model simply carries no length
        friction = {"length_um": None, "error": str(error)}
    provenance = {"method": "second_order", "options": estimator.get_params(),
                  "records": [{"name": sweep.name, "samples": sweep.n_samples, "fs": sweep.fs}],
                  "friction_records": [{"name": r.name, "samples": r.n_samples} for r in records]}
    report = {"rms_residual_um": estimator.rms_residual_um_, "natural_frequency_hz": estimator.natural_frequency_hz_,
              "damping_ratio": estimator.damping_ratio_, "static_gain_um_per_v": estimator.static_gain_um_per_v_,
              "arx": estimator.arx_, "friction": friction}
    return estimator.model(fitted_on=provenance), report


METHODS: dict[str, Callable] = {"sandwich": _fit_sandwich, "hammerstein": _fit_hammerstein,
                                "hammerstein_delay": _fit_hammerstein_delay, "pi": _fit_pi,
                                "arx": _fit_arx, "second_order": _fit_second_order}


def identify(method: str, *, sweep: Dataset, degenerate: Dataset | None = None, heldout: Dataset | None = None,
             extra: list[Dataset] = (), validation: Dataset | None = None, options: dict[str, Any] | None = None,
             progress: Progress = lambda fraction, message: None) -> IdentificationResult:
    """Fit ``method`` on the records; score a free-run simulation on ``validation`` if given.

    ``extra``: further identification records every method is fitted on as well (the
    project's pulse sweep, for one). ``heldout`` chooses the sandwich's hysteresis family.
    """
    from piezolab.identify.registry import METHOD_NAMES

    assert set(METHOD_NAMES) == set(METHODS), "piezolab.identify.registry and procedure.METHODS disagree"
    if method not in METHODS:
        raise ValueError(f"method: unknown identification method {method!r}; known: {sorted(METHODS)}")
    extra = list(extra)
    records = [d for d in (degenerate, sweep, heldout, validation, *extra) if d is not None]
    rates = {d.fs for d in records}
    if len(rates) > 1:
        raise ValueError(f"datasets: all records must share one sample rate, got {sorted(rates)} Hz")
    progress(0.05, f"fitting {method}")
    start = time.perf_counter()
    model, report = METHODS[method](degenerate, sweep, heldout, extra, dict(options or {}), progress)
    fit_seconds = time.perf_counter() - start
    if isinstance(model, SandwichModel):
        # The records' noise and the model's held-out error travel with the model: what a design on
        # it needs (the IMC filter tuned on the model, piezolab.control.imc_tuning) and only this run has.
        figures = uncertainty(model, degenerate if degenerate is not None else sweep, heldout)
        model = model.with_parts(fitted_on={**(model.fitted_on or {}), "uncertainty": figures})
    metrics = None
    report = {**report, "fit_seconds": fit_seconds}
    if validation is not None:
        progress(0.95, "validating")
        metrics = validation_metrics(validation.y, model.simulate(validation.u)).to_dict()
        metrics["fit_seconds"] = fit_seconds
        outside = outside_identified_range(validation.u, [d for d in (degenerate, sweep, *extra) if d is not None])
        if outside is not None:
            report["validation_outside_identified_range"] = outside
    return IdentificationResult(model, metrics, report, fit_seconds)


def outside_identified_range(u: np.ndarray, records: list[Dataset]) -> dict[str, Any] | None:
    """Where ``u`` leaves the commands' range of the identification ``records`` (by more than 1 % of
    that range): the share of its samples outside and the farthest excursion, V. A model is
    fitted only where its records took the stage; beyond that it extrapolates, and a validation
    record that goes there scores the extrapolation (the procedure says so rather than hiding it).
    None when ``u`` stays inside."""
    commands = np.concatenate([np.asarray(d.u, dtype=np.float64) for d in records])
    low, high = float(commands.min()), float(commands.max())
    margin = 0.01 * max(high - low, 1e-12)
    u = np.asarray(u, dtype=np.float64)
    below, above = u < low - margin, u > high + margin
    if not (below.any() or above.any()):
        return None
    excursion = max(float(low - u.min()) if below.any() else 0.0, float(u.max() - high) if above.any() else 0.0)
    return {"identified_range_v": [low, high], "share_outside": float(np.mean(below | above)),
            "max_excursion_v": excursion,
            "message": f"{100 * np.mean(below | above):.1f} % of the validation commands lie outside the "
                       f"identification records' range {low:.2f}…{high:.2f} V (up to {excursion:.2f} V beyond): "
                       "the model extrapolates there"}


def simulate_json(model_json: dict[str, Any], u: np.ndarray) -> np.ndarray:
    """Free-run simulation of a serialised model (the REST layer's /simulate)."""
    from piezolab.models import model_from_json

    return model_from_json(model_json).simulate(np.asarray(u, dtype=np.float64))
