"""What the panel's launch button queues: the POST /api/runs body for the designed signal (docs/rest.md)."""

import pytest

from backend.panels.run_specs import (LaunchRefused, describe_launch, identification_slot, launch_spec,
                                      newest_sandwich_model)
from backend.runs.schemas import IdentificationRunCreate, TrackingRunCreate
from piezolab.signals import design


def test_an_excitation_queues_an_identification_run_with_it_as_the_sweep():
    params = design("swept_sine", {"A_m": 2.0}).params.model_dump()
    spec = launch_spec("swept_sine", "command", params, "xt1")
    assert spec == {"kind": "identification", "stage": "xt1",
                    "axes": {"x": {"signals": {"sweep": {"type": "swept_sine", "params": params}}}}}
    IdentificationRunCreate.model_validate(spec)  # the backend's own schema accepts it


@pytest.mark.parametrize(("signal_type", "slot"), [("degenerated", "degenerate"), ("xt_validation", "validation"),
                                                   ("multisine", "sweep"), ("prbs", "sweep")])
def test_the_degenerated_and_validation_signals_go_to_their_own_records(signal_type, slot):
    assert identification_slot(signal_type) == slot
    spec = launch_spec(signal_type, "command", {}, "xt1")
    assert list(spec["axes"]["x"]["signals"]) == [slot]
    assert f"`{slot}`" in describe_launch(signal_type, "command")


def test_a_reference_queues_a_tracking_run_with_the_sandwich_imc_and_the_given_model():
    params = design("xt_reference").params.model_dump()
    spec = launch_spec("xt_reference", "reference", params, "xt2", sandwich_model="m-123")
    assert spec == {"kind": "tracking", "stage": "xt2", "placement": "colocated",
                    "axes": {"x": {"controller": {"type": "imc", "model": "m-123"},
                                   "reference": {"type": "xt_reference", "params": params}}}}
    TrackingRunCreate.model_validate(spec)
    assert "tracking" in describe_launch("xt_reference", "reference")


def test_a_reference_without_a_model_is_refused_saying_what_to_do_first():
    with pytest.raises(LaunchRefused, match="no sandwich model identified on stage 'xt1'.*identification run"):
        launch_spec("xt_reference", "reference", {}, "xt1", sandwich_model=None)


def test_the_newest_sandwich_model_is_the_first_run_listed_that_has_one():
    runs = [  # newest first, as RunManager.list gives them
        {"id": "r3", "models": None},
        {"id": "r2", "models": {"x": {"hammerstein": "m-h", "sandwich": "m-new"}}},
        {"id": "r1", "models": {"x": {"sandwich": "m-old"}}},
    ]
    assert newest_sandwich_model(runs) == "m-new"
    assert newest_sandwich_model(runs, axis="y") is None
    assert newest_sandwich_model([]) is None
