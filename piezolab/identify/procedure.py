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
    report: dict[str, Any] = field(default_factory=dict)
    fit_seconds: float = 0.0


def _estimator(cls: type, options: dict[str, Any]) -> Any:
    try:
        return cls(**options)
    except TypeError as error:
        raise ValueError(f"options: {error}") from None


def _fit_arx(degenerate, sweep, heldout, options, progress):
    from piezolab.identify.baselines import ARXEstimator

    return _estimator(ARXEstimator, options).fit(sweep.u, sweep.y).model_, {}


def _fit_pi(degenerate, sweep, heldout, options, progress):
    from piezolab.identify.baselines import PIEstimator

    return _estimator(PIEstimator, options).fit(sweep.u, sweep.y).model_, {}


METHODS: dict[str, Callable] = {"arx": _fit_arx, "pi": _fit_pi}


def identify(method: str, *, sweep: Dataset, degenerate: Dataset | None = None, heldout: Dataset | None = None,
             validation: Dataset | None = None, options: dict[str, Any] | None = None,
             progress: Progress = lambda fraction, message: None) -> IdentificationResult:
    """Fit ``method`` on the records; score a free-run simulation on ``validation`` if given."""
    if method not in METHODS:
        raise ValueError(f"method: unknown identification method {method!r}; known: {sorted(METHODS)}")
    records = [d for d in (degenerate, sweep, heldout, validation) if d is not None]
    rates = {d.fs for d in records}
    if len(rates) > 1:
        raise ValueError(f"datasets: all records must share one sample rate, got {sorted(rates)} Hz")
    progress(0.05, f"fitting {method}")
    start = time.perf_counter()
    model, report = METHODS[method](degenerate, sweep, heldout, dict(options or {}), progress)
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
