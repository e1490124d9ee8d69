"""The signal-design panel's controls come from the signal schemas: one per parameter, bounded and typed."""

import math

import pytest

from backend.panels.schema_form import (FLOAT_SLIDER_STEPS, control_spec, control_specs, float_decimals,
                                        params_from_values)
from piezolab.signals import SIGNAL_TYPES, SignalValidationError, design, signal_schemas


@pytest.mark.parametrize("signal_type", sorted(SIGNAL_TYPES))
def test_every_parameter_of_every_signal_type_gets_a_control(signal_type):
    schema = signal_schemas()[signal_type]
    specs = control_specs(schema)
    assert [spec.name for spec in specs] == list(schema["properties"])
    for spec in specs:
        prop = schema["properties"][spec.name]
        assert spec.integer == (prop["type"] == "integer")
        assert spec.initial == prop["default"] and isinstance(spec.initial, int if spec.integer else float)
        assert spec.hint == prop["description"]


@pytest.mark.parametrize("signal_type", sorted(SIGNAL_TYPES))
def test_the_controls_initial_values_design_the_papers_signal(signal_type):
    specs = control_specs(signal_schemas()[signal_type])
    params = params_from_values(specs, {spec.name: spec.initial for spec in specs})
    assert design(signal_type, params).params == design(signal_type).params


def test_a_parameter_bounded_on_both_sides_is_an_integer_slider():
    spec = control_spec("register_length", signal_schemas()["degenerated"]["properties"]["register_length"])
    assert (spec.kind, spec.minimum, spec.maximum, spec.step, spec.initial) == ("slider", 2, 32, 1, 8)
    assert spec.label == "register_length (bits)"


def test_an_open_ended_parameter_is_a_number_input_bounded_below_by_its_exclusive_minimum():
    spec = control_spec("f_m", signal_schemas()["swept_sine"]["properties"]["f_m"])
    assert spec.kind == "number" and not spec.integer
    assert spec.minimum == 0.0 and spec.maximum is None and spec.step is None
    assert spec.label == "f_m (Hz)"


def test_an_unbounded_parameter_has_no_widget_bounds():
    spec = control_spec("phi", signal_schemas()["swept_sine"]["properties"]["phi"])
    assert spec.kind == "number" and spec.minimum is None and spec.maximum is None
    assert spec.label == "phi (rad)"


def test_a_bounded_float_slider_moves_in_a_thousand_steps():
    spec = control_spec("gain", {"type": "number", "minimum": 0.0, "maximum": 2.0, "default": 1.0,
                                 "description": "Gain (V/V)"})
    assert spec.kind == "slider" and spec.step == pytest.approx(2.0 / FLOAT_SLIDER_STEPS)
    assert spec.label == "gain (V/V)"


def test_a_description_without_a_unit_labels_with_the_name_only():
    spec = control_spec("n_pulses", signal_schemas()["xt_validation"]["properties"]["n_pulses"])
    assert spec.label == "n_pulses"


def test_a_parameter_that_is_not_a_number_is_refused_by_name():
    with pytest.raises(ValueError, match="'shape'.*'string'"):
        control_spec("shape", {"type": "string", "default": "sine"})


def test_integers_sent_as_floats_by_the_browser_become_integers_again():
    specs = control_specs(signal_schemas()["degenerated"])
    params = params_from_values(specs, {"m_A": 0.02, "m_f": 0.004, "register_length": 9.0, "n_samples": 800.0})
    assert params == {"m_A": 0.02, "m_f": 0.004, "register_length": 9, "n_samples": 800}
    assert isinstance(params["register_length"], int) and isinstance(params["m_A"], float)


def test_a_fractional_or_non_finite_integer_is_passed_on_for_design_to_name():
    specs = control_specs(signal_schemas()["degenerated"])
    params = params_from_values(specs, {"m_A": math.nan, "m_f": 0.003, "register_length": 8.5, "n_samples": 700})
    assert params["register_length"] == 8.5 and math.isnan(params["m_A"])
    with pytest.raises(SignalValidationError) as raised:
        design("degenerated", params)
    fields = {error.field for error in raised.value.errors}
    assert {"m_A", "register_length"} <= fields


@pytest.mark.parametrize(("default", "decimals"), [(0.01, 5), (0.0003, 7), (800.0, 3), (1.1, 3), (0.0, 3), (1e-15, 12)])
def test_a_float_input_takes_decimals_down_to_a_thousandth_of_its_default(default, decimals):
    assert float_decimals(default) == decimals


def test_integers_take_no_decimals_and_floats_resolve_below_their_default():
    specs = {spec.name: spec for spec in control_specs(signal_schemas()["degenerated"])}
    assert specs["n_samples"].decimals is None
    assert specs["m_A"].decimals == 5  # 0.009 can be typed over the paper's 0.01
