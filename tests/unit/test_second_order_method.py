"""Identification method ``second_order``: CC eq. 3's linear part from a record on ``cc-actuator``."""

from __future__ import annotations

import json

import numpy as np
import pytest

from piezolab.datasets import Dataset
from piezolab.identify.continuous import identification_excitation
from piezolab.identify.procedure import METHODS, identify
from piezolab.models import SecondOrderModel, model_from_json
from piezolab.plants import make_plant
from piezolab.plants.cc_actuator import CC_PARAMETERS
from services.ident.messages import DatasetRefs, JobRequest

FS = 30000.0
P = CC_PARAMETERS  # PLANT.md: m 0.1 kg, c 63 N·s/m, k 1e6 N/m, T 5 N/V
TRUTH = {"k_over_T": P.k / P.T, "c_over_T": P.c / P.T, "m_over_T": P.m / P.T}  # 2e5, 12.6, 0.02


def record(seed: int, *, friction_free: bool, name: str) -> Dataset:
    """The module's multisine played from rest, as an identification run records it (applied, measured)."""
    plant = make_plant("cc-actuator", seed=0, friction_free=friction_free)
    columns = plant.run(identification_excitation(30000, seed=seed)[:, None]).columns
    return Dataset(columns["x.applied"], columns["x.measured"], FS, name=name)


@pytest.fixture(scope="module")
def friction_free_fit():
    return identify("second_order", sweep=record(0, friction_free=True, name="sweep"),
                    validation=record(1, friction_free=True, name="validation"))


def test_method_is_registered_and_accepted_by_the_ident_service():
    assert "second_order" in METHODS
    request = JobRequest(method="second_order", datasets=DatasetRefs(sweep="d1"))
    assert request.method == "second_order"


def test_fits_the_friction_free_record_within_0_01_percent_of_plant_md(friction_free_fit):
    model = friction_free_fit.model
    assert isinstance(model, SecondOrderModel)
    for name, truth in TRUTH.items():
        assert getattr(model, name) == pytest.approx(truth, rel=1e-4), name
    assert model.fs == FS
    # free run on another multisine (seed 1): at the sensor's noise (2 nm RMS)
    assert friction_free_fit.metrics["rms_err_um"] < 0.003
    assert friction_free_fit.report["rms_residual_um"] < 0.003
    assert friction_free_fit.report["natural_frequency_hz"] == pytest.approx(
        np.sqrt(P.k / P.m) / (2 * np.pi), rel=1e-4)  # 503.3 Hz


def test_model_json_round_trip_simulates_bit_for_bit(friction_free_fit):
    model = friction_free_fit.model
    data = json.loads(json.dumps(model.to_json()))
    assert data["schema"] == "piezolab.model/1" and data["type"] == "second_order"
    assert data["fitted_on"]["method"] == "second_order"
    again = model_from_json(data)
    u = identification_excitation(3000, seed=5)
    assert np.array_equal(again.simulate(u), model.simulate(u))
    assert again.controller_settings() == {name: getattr(model, name) for name in TRUTH}


def test_record_with_friction_gives_the_biased_ratios_the_docstring_states():
    # What an identification run on stage cc1 sees (the stage cannot switch its friction off).
    fit = identify("second_order", sweep=record(0, friction_free=False, name="sweep"))
    model = fit.model
    assert model.k_over_T == pytest.approx(TRUTH["k_over_T"], rel=2e-3)
    assert 3.0 < model.c_over_T / TRUTH["c_over_T"] < 4.0  # pre-sliding damping σ1 in parallel with c
    assert model.m_over_T / TRUTH["m_over_T"] == pytest.approx(0.78, abs=0.03)


def test_bad_options_and_parameters_name_the_field():
    sweep = record(0, friction_free=True, name="sweep")
    with pytest.raises(ValueError, match="options"):
        identify("second_order", sweep=sweep, options={"family": "nn"})
    with pytest.raises(ValueError, match="max_nfev"):
        identify("second_order", sweep=sweep, options={"max_nfev": 0})
    with pytest.raises(ValueError, match="second_order.c_over_T"):
        SecondOrderModel(2e5, -1.0, 0.02)
    with pytest.raises(ValueError, match="model.params.m_over_T"):
        model_from_json({"schema": "piezolab.model/1", "type": "second_order",
                         "params": {"k_over_T": 2e5, "c_over_T": 12.6, "fs": FS}, "fitted_on": None})
