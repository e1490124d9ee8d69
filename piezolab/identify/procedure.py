"""One entry point for every identification method: records in, model + figures out.

``identify(method, degenerate=…, sweep=…, validation=…, options=…)`` is what the
identification service runs for a job and what ``piezolab bench ident`` times. Options
are the estimator's own settings (plus ``family`` for the sandwich); unknown options
are errors naming the option.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any, Callable

import numpy as np

from piezolab.datasets import Dataset
from piezolab.metrics import validation_metrics

Progress = Callable[[float, str], None]


@dataclass
class IdentificationResult:
    model: Any
    metrics: dict[str, float] | None
    report: dict[str, Any] = field(default_factory=dict)  # JSON-safe: models in it are serialised
    fit_seconds: float = 0.0


def _estimator(cls: type, options: dict[str, Any]) -> Any:
    try:
        return cls(**options)
    except TypeError as error:
        raise ValueError(f"options: {error}") from None


def _concatenated(records: list[Dataset]) -> tuple[np.ndarray, np.ndarray]:
    # Single-record estimators see the identification records end to end; the few
    # samples at each junction (a record restarting from rest) are a negligible share.
    return np.concatenate([d.u for d in records]), np.concatenate([d.y for d in records])


def _fit_arx(degenerate, sweep, heldout, extra, options, progress):
    from piezolab.identify.baselines import ARXEstimator

    return _estimator(ARXEstimator, options).fit(*_concatenated([sweep, *extra])).model_, {}


def _fit_pi(degenerate, sweep, heldout, extra, options, progress):
    from piezolab.identify.baselines import PIEstimator

    return _estimator(PIEstimator, options).fit(*_concatenated([sweep, *extra])).model_, {}


def _fit_sandwich_like(degenerate, sweep, heldout, extra, options, progress, *, fixed_l1=None):
    from piezolab.identify.step2 import fit_sandwich

    options = dict(options)
    family = options.pop("family", "auto")
    known = {"family_settings", "select_by", "refine_epochs", "inverse"}
    unknown = sorted(set(options) - known)
    if unknown:
        raise ValueError(f"options: unknown option {unknown[0]!r}; known: family, {', '.join(sorted(known))}")
    if degenerate is None:
        raise ValueError("datasets.degenerate: the sandwich procedure needs the degenerated (step-1) record")
    progress(0.1, "step 1 (RGIA), step 2 per family, joint refinement")
    fit = fit_sandwich(degenerate.u, degenerate.y, sweep.u, sweep.y,
                       heldout=(heldout.u, heldout.y) if heldout is not None else None,
                       extra=[(d.u, d.y) for d in extra], family=family, fixed_l1=fixed_l1, **options)
    families = {name: {"model": r.model.to_json(), "heldout_max_err_um": r.heldout_max, "heldout_rms_err_um": r.heldout_rms,
                       "identification_rms_um": r.identification_rms, "start": r.start,
                       "fit_seconds": r.seconds.get("total", 0.0) + r.seconds.get("inverse", 0.0)}
                for name, r in fit.families.items()}
    report = {"family": fit.family, "families": families, "heldout": fit.heldout, "select_by": fit.select_by,
              "timings": fit.timings}
    # Provenance in the model itself: what it was fitted on and with which settings.
    provenance = {"method": "hammerstein" if fixed_l1 is not None else "sandwich", "family": fit.family,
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

    return _fit_sandwich_like(degenerate, sweep, heldout, extra, options, progress, fixed_l1=LTIModel((1.0,)))


METHODS: dict[str, Callable] = {"sandwich": _fit_sandwich, "hammerstein": _fit_hammerstein, "pi": _fit_pi,
                                "arx": _fit_arx}


def identify(method: str, *, sweep: Dataset, degenerate: Dataset | None = None, heldout: Dataset | None = None,
             extra: list[Dataset] = (), validation: Dataset | None = None, options: dict[str, Any] | None = None,
             progress: Progress = lambda fraction, message: None) -> IdentificationResult:
    """Fit ``method`` on the records; score a free-run simulation on ``validation`` if given.

    ``extra``: further identification records every method is fitted on as well (the
    project's pulse sweep, for one). ``heldout`` chooses the sandwich's hysteresis family.
    """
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
    metrics = None
    if validation is not None:
        progress(0.95, "validating")
        metrics = validation_metrics(validation.y, model.simulate(validation.u)).to_dict()
        metrics["fit_seconds"] = fit_seconds
    return IdentificationResult(model, metrics, {**report, "fit_seconds": fit_seconds}, fit_seconds)


def simulate_json(model_json: dict[str, Any], u: np.ndarray) -> np.ndarray:
    """Free-run simulation of a serialised model (the REST layer's /simulate)."""
    from piezolab.models import model_from_json

    return model_from_json(model_json).simulate(np.asarray(u, dtype=np.float64))
