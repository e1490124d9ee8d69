"""Identification: estimators of scikit-learn's shape (settings in ``__init__``, ``fit`` returns self)."""

from piezolab.identify._settings import SettingsError
from piezolab.identify.degenerate import (
    NormalisedTruth,
    SandwichOrders,
    normalise_truth,
    one_step_prediction,
    simulate_sandwich,
)
from piezolab.identify.nls import DegenerateSandwichNLS
from piezolab.identify.rgia import RGIAState, convergence_factor, forgetting_factor, rgia_step
from piezolab.identify.step1 import ConvergenceWarning, DegenerateSandwichRGIA, step1_report
