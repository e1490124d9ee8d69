"""The IMC filter chosen on the identified model (piezolab.control.imc_tuning)."""

from __future__ import annotations

import numpy as np
import pytest

from piezolab.control.imc_tuning import GRID, measurement_noise_um, tune_imc_filter
from piezolab.models import LTIModel, SandwichModel
from piezolab.models.hysteresis_models import BoucWenHysteresis
from piezolab.plants.xt_stage import XT_AXES
from piezolab.signals import design

REF = design("xt_reference", {}, 30000.0).samples[:1500]


def _model(l1_zero: float = 0.0) -> SandwichModel:
    """PLANT.md's X sandwich; with ``l1_zero`` L1 gets that zero (static gain kept)."""
    a = XT_AXES["x"]
    h = BoucWenHysteresis(a.d, a.alpha, a.beta, a.gamma)
    b1 = (0.0, a.b1) if l1_zero == 0.0 else (0.0, a.b1 / (1 - l1_zero), -l1_zero * a.b1 / (1 - l1_zero))
    return SandwichModel(LTIModel(b1, (1.0, -a.a1, -a.a2)), h, LTIModel((0.0, a.e1, a.e2), (1.0, -a.c1, -a.c2)),
                         h.inverse())


def test_the_noise_estimate_sees_white_noise_on_a_smooth_record_and_ignores_its_jumps():
    rng = np.random.default_rng(3)
    t = np.arange(30000) / 30000.0
    smooth = 10 + 5 * np.sin(2 * np.pi * 3 * t) + np.where(np.sin(2 * np.pi * 40 * t) > 0, 1.0, 0.0)  # with jumps
    for sigma in (0.002, 0.005):
        assert measurement_noise_um(smooth + sigma * rng.standard_normal(len(t))) == pytest.approx(sigma, rel=0.05)
    with pytest.raises(ValueError, match="y: at least"):
        measurement_noise_um(np.zeros(5))


def test_the_choice_is_a_grid_member_with_every_candidate_scored_and_deterministic():
    model = _model()
    first = tune_imc_filter(model, REF, 0.003, gain_margin=0.01)
    assert (first.a_f, first.n) in GRID
    assert [(c["a_f"], c["n"]) for c in first.candidates] == list(GRID)
    best = min(c["worst_max_err_um"] for c in first.candidates)
    assert [c for c in first.candidates if (c["a_f"], c["n"]) == (first.a_f, first.n)][0]["worst_max_err_um"] == best
    again = tune_imc_filter(model, REF, 0.003, gain_margin=0.01)
    assert again.to_dict() == first.to_dict()


def test_noise_through_a_dropped_l1_zero_asks_for_a_slower_filter_than_without_noise():
    """The ratchet the module describes: without noise the filters score alike; noise asks for a slower one."""
    model = _model(l1_zero=-0.9)  # a ringing zero: the inverse drops it
    quiet = [c["worst_max_err_um"] for c in tune_imc_filter(model, REF, 0.0, gain_margin=0.0).candidates]
    assert max(quiet) < 1.2 * min(quiet)
    noisy = tune_imc_filter(model, REF, 0.005, gain_margin=0.0)
    assert (noisy.a_f, noisy.n) != GRID[0]
    scores = {(c["a_f"], c["n"]): c["worst_max_err_um"] for c in noisy.candidates}
    assert scores[(noisy.a_f, noisy.n)] < 0.5 * scores[GRID[0]]


def test_bad_inputs_are_refused_naming_them():
    with pytest.raises(ValueError, match="reference"):
        tune_imc_filter(_model(), REF[:100], 0.003)
    with pytest.raises(ValueError, match="noise_um"):
        tune_imc_filter(_model(), REF, float("nan"))
