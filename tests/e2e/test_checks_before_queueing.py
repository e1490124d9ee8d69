"""Every bad run or batch is refused at submission (422 naming the field), nothing is queued, never a 500.

A real stage, identification service and backend on free loopback ports. Each case is one
the attacks and the fuzzer found queued (201, then a failed run) or answered with a 500.
"""

from __future__ import annotations

import json
import urllib.error
import urllib.request

import pytest
from rest_client import announced_body, request

from stack.launch import free_port, running
from stack.settings import Settings

pytestmark = pytest.mark.service


@pytest.fixture(scope="module")
def base(tmp_path_factory):
    settings = Settings(data_dir=tmp_path_factory.mktemp("var"), zenoh_port=free_port(), http_port=free_port(),
                        viser_port=free_port(), extra_stages=[])
    with running(settings, ("stage", f"stage {settings.stage_id} ready"), ("ident", f"ident {settings.ident_id} ready"),
                 ("backend", "backend ready")):
        yield f"http://127.0.0.1:{settings.http_port}"


def _run(controller=None, **extra):
    return {"kind": "tracking", "stage": "xt1", **extra,
            "axes": {"x": {"controller": controller or {"type": "pid", "kp": 0.39, "ki": 0.12, "kd": 0.31},
                           "reference": {"type": "xt_reference", "params": {"n_samples": 600}},
                           "initial_offset_um": 3.0}}}


def _raw(base, method, path, data: bytes, content_type="application/json"):
    http = urllib.request.Request(base + path, data=data, method=method, headers={"Content-Type": content_type})
    try:
        with urllib.request.urlopen(http, timeout=30) as response:
            return response.status, json.loads(response.read()), dict(response.headers)
    except urllib.error.HTTPError as error:
        return error.code, json.loads(error.read()), dict(error.headers)


def _runs(base):
    status, runs, _ = request(base, "GET", "/api/runs")
    assert status == 200
    return runs["count"]


def _refused(status, body, field):
    assert status == 422, body
    assert set(body) == {"error"} and body["error"]["code"] == "validation_error", body
    assert field in [f["field"] for f in body["error"]["fields"]], body


@pytest.mark.parametrize("stage", ["../xt1", "*", "x y", "xt1/loop", "$*"])
def test_a_stage_that_is_no_key_chunk_is_422_for_runs_and_batches(base, stage):
    before = _runs(base)
    status, body, _ = request(base, "POST", "/api/runs", _run(stage=stage))
    _refused(status, body, "stage")
    status, body, _ = request(base, "POST", "/api/batches", {"name": "b", "runs": [_run(), _run(stage=stage)]})
    _refused(status, body, "runs.1.stage")
    # The connection is fine afterwards (a 500 used to reset the next keep-alive request).
    status, _, _ = request(base, "GET", "/api/health")
    assert status == 200
    assert _runs(base) == before


@pytest.mark.parametrize(("controller", "field"), [
    ({"type": "bogus"}, "axes.x.controller.type"),
    ({"kp": 0.3}, "axes.x.controller.type"),
    ({"type": "pid", "kp": "abc"}, "axes.x.controller.kp"),
    ({"type": "pid", "kp": 0.3, "gain": 2}, "axes.x.controller"),
    ({"type": "pid", "kp": 0.3, "u_min": 5, "u_max": 1}, "axes.x.controller.u_min"),
    ({"type": "imc", "a_f": 0.3}, "axes.x.controller"),  # an IMC controller needs its model
    ({"type": "compound", "k_over_T": 2e5, "c_over_T": 12.6, "m_over_T": 0.02, "q": [1, 1]}, "axes.x.controller.q"),
    ({"type": "compound", "q": [1, 1, 1]}, "axes.x.controller.model"),  # no linear part: no default one
    ({"type": "imc", "model": "job-000000000000", "a_f": 0.3}, "axes.x.controller.model"),
])
def test_controllers_are_checked_against_the_registry_before_queueing(base, controller, field):
    before = _runs(base)
    status, body, _ = request(base, "POST", "/api/runs", _run(controller))
    _refused(status, body, field)
    assert _runs(base) == before


@pytest.mark.parametrize(("raw", "field"), [
    ('"kp": NaN', "axes.x.controller.kp"),
    ('"kp": Infinity', "axes.x.controller.kp"),
])
def test_non_finite_numbers_are_refused(base, raw, field):
    body = json.dumps(_run({"type": "pid", "kp": 0.5})).replace('"kp": 0.5', raw).encode()
    status, error, _ = _raw(base, "POST", "/api/runs", body)
    _refused(status, error, field)
    body = json.dumps(_run(placement="remote", watchdog_ms=100.0)).replace('"watchdog_ms": 100.0', '"watchdog_ms": Infinity')
    status, error, _ = _raw(base, "POST", "/api/runs", body.encode())
    _refused(status, error, "watchdog_ms")
    body = json.dumps(_run()).replace('"initial_offset_um": 3.0', '"initial_offset_um": NaN')
    status, error, _ = _raw(base, "POST", "/api/runs", body.encode())
    _refused(status, error, "axes.x.initial_offset_um")


@pytest.mark.parametrize(("options", "field"), [
    ({"family": "lugre"}, "options.family"),
    ({"famly": "gpi"}, "options"),
    ({"select_by": "median"}, "options.select_by"),
    ({"family_settings": {"gpi": {"n_plays": 3}}}, "options.family_settings.gpi"),
    ({"refine_epochs": {"bw": -1}}, "options.refine_epochs.bw"),
    ({"structure": {"orders": 3}}, "options.structure"),
])
def test_identification_options_are_checked_before_the_stage_plays_a_record(base, options, field):
    """A bad option used to be queued, the records played on the stage, and the run fail at its jobs."""
    before = _runs(base)
    run = {"kind": "identification", "stage": "xt1", "axes": {"x": {}}, "options": options}
    status, body, _ = request(base, "POST", "/api/runs", run)
    _refused(status, body, field)
    status, body, _ = request(base, "POST", "/api/batches", {"name": "b", "runs": [_run(), run]})
    _refused(status, body, f"runs.1.{field}")
    assert _runs(base) == before


def test_a_batch_with_one_bad_run_queues_none_of_them(base):
    before = _runs(base)
    status, body, _ = request(base, "POST", "/api/batches", {"name": "b", "runs": [_run(), _run({"type": "bogus"})]})
    _refused(status, body, "runs.1.axes.x.controller.type")
    status, body, _ = request(base, "POST", "/api/batches", {"name": "b", "runs": [{}]})
    _refused(status, body, "runs.0")
    assert _runs(base) == before


def test_a_good_run_still_queues(base):
    status, body, headers = request(base, "POST", "/api/runs", _run())
    assert status == 201 and headers["location"] == f"/api/runs/{body['id']}", body


def test_undecodable_bodies_are_422_not_400(base):
    for path in ("/api/runs", "/api/signals/preview", "/api/models", "/api/batches"):
        status, body, _ = _raw(base, "POST", path, b"\xff\xfe{not json")
        _refused(status, body, "body")


def test_405_says_which_methods_the_path_allows(base):
    status, body, headers = _raw(base, "PUT", "/api/batches", b"{}")
    assert status == 405 and body["error"]["code"] == "method_not_allowed"
    assert set(headers["allow"].split(", ")) == {"GET", "POST"}, headers
    # A concrete path that a template also matches (/api/runs/{run_id}) allows its own methods only.
    status, body, headers = _raw(base, "PUT", "/api/runs/check", b"{}")
    assert status == 405 and headers["allow"] == "POST", headers


def test_bodies_over_the_limit_are_413_before_they_are_parsed(base):
    # simulate answers as many samples as it is given: bounded by its body limit and u's length.
    status, body = announced_body(base, "/api/models/job-000000000000/simulate", 200 << 20)
    assert status == 413 and body["error"]["code"] == "too_large" and body["error"]["fields"][0]["limit"] > 0, body
    status, body = announced_body(base, "/api/runs", 2 << 20)
    assert status == 413, body
    status, body, _ = _raw(base, "POST", "/api/models/job-000000000000/simulate",
                           json.dumps({"u": [1.0] * 200_001}).encode())
    _refused(status, body, "u")
    status, body, _ = _raw(base, "POST", "/api/models/job-000000000000/simulate", b'{"u": [1.0, NaN]}')
    _refused(status, body, "u")
    assert "sample 1" in body["error"]["message"], body
