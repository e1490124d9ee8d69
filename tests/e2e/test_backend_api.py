"""The backend end to end: real stage and backend processes on free ports, HTTP over loopback."""

import time
import urllib.request

import pytest

from stack.launch import free_port, running
from stack.settings import Settings
from rest_client import request


def _call(base, method, path, body=None):
    return request(base, method, path, body)[:2]


@pytest.fixture(scope="module")
def api(tmp_path_factory):
    settings = Settings(zenoh_port=free_port(), http_port=free_port(), viser_port=free_port(), data_dir=tmp_path_factory.mktemp("var"),
                        stage_id="xtb")
    with running(settings, ("stage", "stage xtb ready"), ("backend", "backend ready")):
        yield f"http://127.0.0.1:{settings.http_port}"


def _stages_until_found(base, stage_id, timeout_s=20.0):
    deadline = time.monotonic() + timeout_s
    while True:  # gossip needs a moment to join the backend to the stage
        status, body = _call(base, "GET", "/api/stages")
        if status == 200 and any(s["id"] == stage_id for s in body["data"]) or time.monotonic() > deadline:
            return status, body
        time.sleep(0.2)


def _assert_error_shape(body, code):
    assert set(body) == {"error"}
    assert set(body["error"]) == {"code", "message", "fields"}
    assert body["error"]["code"] == code
    assert body["error"]["message"]


def test_health(api):
    status, body = _call(api, "GET", "/api/health")
    assert status == 200
    assert body["status"] == "ok" and body["version"]
    assert body["bus"]["mode"] == "peer" and body["bus"]["endpoint"].startswith("tls/127.0.0.1:")  # mutual TLS by default


def test_stages_list_has_the_stage_online_with_its_axes(api):
    status, body = _stages_until_found(api, "xtb")
    assert status == 200
    assert body["count"] == len(body["data"])
    stage = next(s for s in body["data"] if s["id"] == "xtb")
    assert stage["online"] is True and stage["busy"] is False
    assert [axis["name"] for axis in stage["axes"]]
    assert stage["axes"][0]["input_range"] == [0.0, 10.0]


def test_one_stage_and_an_unknown_one(api):
    _stages_until_found(api, "xtb")
    status, body = _call(api, "GET", "/api/stages/xtb")
    assert status == 200 and body["id"] == "xtb" and body["online"] is True
    status, body = _call(api, "GET", "/api/stages/nope")
    assert status == 404
    _assert_error_shape(body, "not_found")
    assert body["error"]["fields"] == []


def test_unknown_route_has_the_error_shape(api):
    status, body = _call(api, "GET", "/api/nothing-here")
    assert status == 404
    _assert_error_shape(body, "not_found")


def test_signal_schemas(api):
    status, body = _call(api, "GET", "/api/signals/schemas")
    assert status == 200
    assert "m_A" in body["degenerated"]["properties"]
    assert body["degenerated"]["x-quantity"] == "command"
    assert body["xt_reference"]["x-quantity"] == "reference"


def test_preview_degenerated(api):
    status, body = _call(api, "POST", "/api/signals/preview", {"type": "degenerated", "params": {}})
    assert status == 200
    assert body["type"] == "degenerated" and body["fs"] == 30000.0 and body["n_samples"] == 700
    assert body["decimation"] == 1 and len(body["samples"]) == 700
    assert body["min"] == pytest.approx(min(body["samples"])) and body["max"] == pytest.approx(max(body["samples"]))
    assert 0.0 <= body["min"] < body["max"] <= 10.0
    assert body["value_range"] == [0.0, 10.0]


def test_preview_decimates_and_uses_the_stage_range(api):
    _stages_until_found(api, "xtb")
    status, body = _call(api, "POST", "/api/signals/preview",
                         {"type": "degenerated", "params": {"n_samples": 700}, "stage": "xtb", "max_points": 100})
    assert status == 200
    assert body["n_samples"] == 700 and body["decimation"] == 7 and len(body["samples"]) == 100
    status, body = _call(api, "POST", "/api/signals/preview", {"type": "xt_reference"})
    assert status == 200 and body["quantity"] == "reference" and body["value_range"] == [0.0, 50.0]


def test_preview_bad_m_A_names_the_field(api):
    status, body = _call(api, "POST", "/api/signals/preview",
                         {"type": "degenerated", "params": {"m_A": 0.005, "m_f": 0.003}})
    assert status == 422
    _assert_error_shape(body, "validation_error")
    first = body["error"]["fields"][0]
    assert first["field"] == "params.m_A"
    assert first["limit"] == pytest.approx(0.006)


def test_preview_unknown_type(api):
    status, body = _call(api, "POST", "/api/signals/preview", {"type": "sawtooth"})
    assert status == 422
    _assert_error_shape(body, "validation_error")
    assert body["error"]["fields"][0]["field"] == "type"


def test_request_validation_has_field_paths(api):
    status, body = _call(api, "POST", "/api/signals/preview", {"type": "sine", "params": [1, 2], "fs": "fast"})
    assert status == 422
    _assert_error_shape(body, "validation_error")
    assert {"params", "fs"} <= {f["field"] for f in body["error"]["fields"]}


def test_openapi_served(api):
    status, body = _call(api, "GET", "/api/openapi.json")
    assert status == 200
    assert body["info"]["title"] == "piezolab"
    for path in ("/api/health", "/api/stages", "/api/stages/{stage_id}", "/api/signals/schemas", "/api/signals/preview"):
        assert path in body["paths"]
    assert "ErrorBody" in body["components"]["schemas"]
    with urllib.request.urlopen(api + "/api/docs", timeout=10) as response:
        assert response.status == 200 and b"swagger" in response.read().lower()
