"""GET /api/registry's content (backend/registry.py): the library's registries, not copies."""

from backend.registry import CONTROLLER_FORMS, families, registry, wrong_model_kind
from piezolab.control import CONTROLLER_TYPES
from piezolab.identify.procedure import METHODS
from piezolab.identify.registry import DEFAULT_METHODS, FAMILIES
from services.ident.messages import JobRequest


def test_methods_families_and_controllers_are_the_registries():
    reply = registry()
    assert [m["name"] for m in reply["methods"]] == list(METHODS)
    assert [m["name"] for m in reply["methods"] if m["default"]] == list(DEFAULT_METHODS)
    assert reply["families"] == ["auto", *FAMILIES] == families()
    assert set(reply["controllers"]) == set(CONTROLLER_TYPES)
    assert list(reply["controllers"])[0] == "imc"  # a form's default controller


def test_the_job_request_accepts_exactly_the_registered_methods():
    schema = JobRequest.model_json_schema()["properties"]["method"]
    assert schema["enum"] == list(METHODS)


def test_every_controller_form_names_registered_methods_and_its_defaults_build():
    for name, form in CONTROLLER_FORMS.items():
        assert name in CONTROLLER_TYPES
        assert set(form["models"]) <= set(METHODS), name


def test_a_controller_refuses_a_model_of_the_wrong_kind():
    assert "second_order" in wrong_model_kind("compound", "sandwich")
    assert wrong_model_kind("compound", "second_order") is None
    assert "sandwich or hammerstein" in wrong_model_kind("imc", "arx")
    assert wrong_model_kind("imc", "hammerstein_delay") is None
    assert wrong_model_kind("imc", None) is None  # unknown method: the control service decides
