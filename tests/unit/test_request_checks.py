"""The request checks that need no stack: Host parsing, the panels' launch rule, a stage's
capabilities against a run, and the catch-all that turns an unexpected error into the one body."""

from __future__ import annotations

import json
import threading
import time
import urllib.error
import urllib.request

import numpy as np
import pytest
import uvicorn
from fastapi import FastAPI

from backend.errors import install_error_handlers
from backend.panels.launch_guard import launch_refusal
from backend.runs.controller_check import check_controllers
from backend.runs.schemas import TrackingRunCreate
from backend.security import allowed_hosts, host_name
from piezolab.models.arx import ARXModel
from piezolab.models.second_order import SecondOrderModel
from services.bus.messages import AxisInfo, StageInfo
from services.control.checks import non_finite_path
from stack.launch import free_port
from stack.settings import Settings

HOSTS = allowed_hosts(Settings())


@pytest.mark.parametrize(("header", "name"), [
    ("127.0.0.1:8600", "127.0.0.1"), ("localhost", "localhost"), ("[::1]:8600", "::1"), ("LocalHost:1", "localhost"),
    ("attacker.example:8600", "attacker.example"), ("", None), ("127.0.0.1:x", None), ("[::1", None),
    ("[::1]8600", None), ("[not-ip]:1", None), (":8600", None),
])
def test_host_names_are_parsed_strictly(header, name):
    assert host_name(header) == name


def test_the_allowed_hosts_are_loopback_the_bind_address_and_the_setting():
    assert HOSTS == {"127.0.0.1", "localhost", "::1"}
    assert allowed_hosts(Settings(bind="0.0.0.0", allowed_hosts="labpc, labpc.example.org")) == HOSTS | {
        "labpc", "labpc.example.org"}
    assert "192.0.2.7" in allowed_hosts(Settings(bind="192.0.2.7"))


def test_the_panels_launch_only_from_their_own_pages():
    assert launch_refusal({"Host": "127.0.0.1:8601", "Origin": "http://127.0.0.1:8601"}, HOSTS) is None
    assert launch_refusal({"Host": "127.0.0.1:8601"}, HOSTS) is None  # no browser
    assert "evil.example" in launch_refusal({"Host": "127.0.0.1:8601", "Origin": "http://evil.example"}, HOSTS)
    assert "attacker.example" in launch_refusal({"Host": "attacker.example:8601",
                                                 "Origin": "http://attacker.example:8601"}, HOSTS)
    assert launch_refusal(None, HOSTS) is not None


def _info(capabilities, controllers):
    axis = AxisInfo(name="x", input_range=(0.0, 10.0), output_range=(0.0, 20.0), sensor_range=(0.0, 20.0))
    return StageInfo(id="vendor1", plant="vendor", simulated=False, sample_rate=10_000.0, axes=[axis],
                     max_samples=100_000, watchdog_ms=50.0, capabilities=capabilities, controllers=controllers)


def _spec(controller, placement="colocated"):
    return TrackingRunCreate.model_validate({
        "kind": "tracking", "stage": "vendor1", "placement": placement,
        "axes": {"x": {"controller": controller, "reference": {"type": "xt_reference"}}}})


def _field(error):
    return error.value.fields[0].field


def _no_models(model, field):
    raise AssertionError(f"no model lookup expected ({field})")


def test_a_stage_without_the_capability_or_the_controller_refuses_at_submission():
    refs = {"x": np.full(100, 5.0)}
    pid = {"type": "pid", "kp": 0.2}
    with pytest.raises(Exception) as error:
        check_controllers(_spec(pid), _info(["playback", "remote_loop"], []), refs, _no_models)
    assert _field(error) == "placement" and error.value.status_code == 422
    with pytest.raises(Exception) as error:
        check_controllers(_spec(pid), _info(["colocated_loop"], ["imc"]), refs, _no_models)
    assert _field(error) == "axes.x.controller.type"
    with pytest.raises(Exception) as error:
        check_controllers(_spec(pid, "remote"), _info(["colocated_loop"], ["pid"]), refs, _no_models)
    assert _field(error) == "placement"
    check_controllers(_spec(pid, "remote"), _info(["remote_loop"], []), refs, _no_models)  # remote: any type
    check_controllers(_spec(pid), _info(["colocated_loop"], ["pid"]), refs, _no_models)


def test_a_model_not_ready_yet_still_gets_the_type_and_number_checks():
    refs = {"x": np.full(100, 5.0)}
    check_controllers(_spec({"type": "imc", "model": "job-1", "a_f": 0.3}), _info(["colocated_loop"], ["imc"]), refs,
                      lambda model, field: None)
    with pytest.raises(Exception) as error:
        check_controllers(_spec({"type": "imc", "model": "job-1", "a_f": float("nan")}),
                          _info(["colocated_loop"], ["imc"]), refs, lambda model, field: None)
    assert _field(error) == "axes.x.controller.a_f"


def test_each_controller_gets_the_model_kind_it_needs():
    """A compound controller's model must be second_order (CC eq. 3); an ARX model is refused at submission."""
    refs = {"x": np.full(100, 5.0)}
    arx = ARXModel(b=(0.5,), a=(1.0, -0.5)).to_json()
    with pytest.raises(Exception) as error:
        check_controllers(_spec({"type": "compound", "model": "m-arx"}), _info(["colocated_loop"], ["compound"]), refs,
                          lambda model, field: arx)
    assert _field(error) == "axes.x.controller.model" and "second_order" in error.value.fields[0].message
    second_order = SecondOrderModel(k_over_T=1.2, c_over_T=3e-4, m_over_T=1e-8, fs=10_000.0).to_json()
    check_controllers(_spec({"type": "compound", "model": "m-2nd"}), _info(["colocated_loop"], ["compound"]), refs,
                      lambda model, field: second_order)


def test_non_finite_numbers_are_found_anywhere_in_a_controller():
    assert non_finite_path({"a": [1.0, {"b": float("inf")}]}, "c") == "c.a.1.b"
    assert non_finite_path({"a": [1.0, 2]}, "c") is None


@pytest.fixture
def failing_app():
    app = FastAPI()
    install_error_handlers(app)

    @app.get("/boom")
    def boom() -> dict:
        raise RuntimeError("a bug")

    @app.get("/fine")
    def fine() -> dict:
        return {"ok": True}

    port = free_port()
    server = uvicorn.Server(uvicorn.Config(app, host="127.0.0.1", port=port, log_level="critical"))
    thread = threading.Thread(target=server.run, daemon=True)
    thread.start()
    deadline = time.monotonic() + 30
    while not server.started:
        assert time.monotonic() < deadline, "uvicorn did not start"
        time.sleep(0.05)
    yield f"http://127.0.0.1:{port}"
    server.should_exit = True
    thread.join(timeout=10)


def test_an_unexpected_error_is_the_one_error_body_with_a_request_id(failing_app, caplog):
    with pytest.raises(urllib.error.HTTPError) as failed:
        urllib.request.urlopen(failing_app + "/boom", timeout=10)
    assert failed.value.code == 500 and failed.value.headers["content-type"] == "application/json"
    body = json.loads(failed.value.read())
    request_id = failed.value.headers["x-request-id"]
    assert body["error"]["code"] == "internal_error" and request_id in body["error"]["message"]
    assert "a bug" not in body["error"]["message"]  # the traceback is for the log, not the client
    assert any(request_id in record.getMessage() for record in caplog.records)
    with urllib.request.urlopen(failing_app + "/fine", timeout=10) as response:
        assert json.loads(response.read()) == {"ok": True}
