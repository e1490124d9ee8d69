"""``"a_f": "tuned"``: the IMC filter chosen on the model when a tracking run starts, from the
figures the model's identification run recorded (piezolab.identify.uncertainty)."""

from __future__ import annotations

import numpy as np
import pytest

from piezolab.control.imc_tuning import GRID, tune_imc_filter
from piezolab.datasets import make_dataset
from piezolab.identify.procedure import identify
from piezolab.identify.step2 import identification_signals
from piezolab.identify.uncertainty import measurement_noise_um, relative_error
from piezolab.models import LTIModel, SandwichModel, model_from_json
from piezolab.models.hysteresis_models import BoucWenHysteresis
from piezolab.plants import make_plant
from piezolab.plants.xt_stage import XT_AXES
from piezolab.signals import design
from services.control.runner import resolve_controller

FS = 30000.0
REF = design("xt_reference", {}, FS).samples[:1500]


def _model(figures: dict | None) -> SandwichModel:
    a = XT_AXES["x"]
    h = BoucWenHysteresis(a.d, a.alpha, a.beta, a.gamma)
    model = SandwichModel(LTIModel((0.0, a.b1), (1.0, -a.a1, -a.a2)), h,
                          LTIModel((0.0, a.e1, a.e2), (1.0, -a.c1, -a.c2)), h.inverse())
    return model if figures is None else model.with_parts(fitted_on={"uncertainty": figures})


def test_an_identification_run_records_its_noise_and_heldout_error_in_the_model():
    records = {}
    for seed, (name, u) in enumerate(identification_signals(FS).items()):
        columns = make_plant("xt-stage", seed=seed).run(np.column_stack([u, np.zeros_like(u)])).columns
        records[name] = make_dataset(columns["x.applied"], columns["x.measured"], FS, name=name)
    result = identify("hammerstein", degenerate=records["degenerated"], sweep=records["swept_sine"],
                      heldout=records["heldout"], options={"family": "bw"})
    figures = result.model.fitted_on["uncertainty"]
    held = records["heldout"]
    assert figures == {"noise_um": measurement_noise_um(records["degenerated"].y), "noise_record": "degenerated",
                       "heldout_relative_error": relative_error(result.model, held.u, held.y),
                       "heldout_record": "heldout"}
    assert 0.0 < figures["noise_um"] < 0.05 and 0.0 < figures["heldout_relative_error"] < 1.0
    # It travels with the model's JSON, which is all a control service receives.
    assert model_from_json(result.model.to_json()).fitted_on["uncertainty"] == figures


def test_tuned_is_the_choice_on_the_model_with_its_recorded_figures():
    model = _model({"noise_um": 0.004, "heldout_relative_error": 0.02})
    notes: dict = {}
    spec = resolve_controller({"type": "imc", "model": model.to_json(), "a_f": "tuned", "reference": "auto"},
                              REF, None, REF, notes=notes)
    want = tune_imc_filter(model, REF, 0.004, gain_margin=0.02)
    assert (spec["a_f"], spec["n"]) == (want.a_f, want.n) and (want.a_f, want.n) in GRID
    assert notes["imc_filter"] == want.to_dict() and len(notes["imc_filter"]["candidates"]) == len(GRID)
    assert notes["imc_filter"]["gain_margin"] == 0.02 and "×(1 ± 0.02)" in notes["imc_filter"]["by"]
    # At submission it is only checked (XT's filter stands in); nothing is simulated.
    checked: dict = {}
    spec = resolve_controller({"type": "imc", "model": model.to_json(), "a_f": "tuned"}, REF, None, REF,
                              tune=False, notes=checked)
    assert (spec["a_f"], spec["n"]) == GRID[0] and checked == {}


@pytest.mark.parametrize("controller, field", [
    ({"type": "imc", "a_f": "tuned"}, "imc.a_f: 'tuned' needs the noise"),
    ({"type": "imc", "a_f": "tuned", "n": 2, "figures": True}, "imc.n: the tuned filter chooses n too"),
    ({"type": "ff_pid", "a_f": "tuned", "kp": 0.1, "figures": True}, "controller.a_f: 'tuned' is an IMC's filter"),
])
def test_tuned_is_refused_where_it_cannot_be_chosen_naming_the_field(controller, field):
    figures = {"noise_um": 0.004, "heldout_relative_error": None} if controller.pop("figures", False) else None
    with pytest.raises(ValueError, match=field):
        resolve_controller({**controller, "model": _model(figures).to_json()}, REF, None, REF, tune=False)


def test_tuned_needs_a_reference_longer_than_the_samples_it_skips():
    model = _model({"noise_um": 0.004, "heldout_relative_error": None})
    with pytest.raises(ValueError, match="imc.a_f: 'tuned' scores the filter after 300 samples"):
        resolve_controller({"type": "imc", "model": model.to_json(), "a_f": "tuned"}, REF[:200], None, REF[:200])
