"""Datasets and models through the backend end to end: real ident and backend processes, HTTP over loopback."""

import io
import json
import time
import urllib.error
import urllib.request
import uuid

import numpy as np
import pytest

from benchmarks.ident import make_records
from piezolab.identify.procedure import simulate_json
from stack.launch import free_port, running
from stack.settings import Settings

pytestmark = pytest.mark.service


def _send(request):
    try:
        with urllib.request.urlopen(request, timeout=60) as response:
            return response.status, json.loads(response.read()), dict(response.headers)
    except urllib.error.HTTPError as error:
        return error.code, json.loads(error.read()), dict(error.headers)


def _call(base, method, path, body=None):
    data = json.dumps(body).encode() if body is not None else None
    request = urllib.request.Request(base + path, data=data, method=method,
                                     headers={"Content-Type": "application/json"} if data else {})
    status, body, _ = _send(request)
    return status, body


def _upload(base, content: bytes, filename: str, **form):
    boundary = uuid.uuid4().hex
    parts = []
    for key, value in form.items():
        parts.append(f'--{boundary}\r\nContent-Disposition: form-data; name="{key}"\r\n\r\n{value}\r\n'.encode())
    parts.append(f'--{boundary}\r\nContent-Disposition: form-data; name="file"; filename="{filename}"\r\n'
                 f"Content-Type: text/csv\r\n\r\n".encode() + content + b"\r\n")
    parts.append(f"--{boundary}--\r\n".encode())
    request = urllib.request.Request(base + "/api/datasets", data=b"".join(parts), method="POST",
                                     headers={"Content-Type": f"multipart/form-data; boundary={boundary}"})
    return _send(request)


def _csv(dataset, columns=("t", "u", "y")) -> bytes:
    t = np.arange(dataset.n_samples) / dataset.fs
    values = {"t": t, "u": dataset.u, "y": dataset.y}
    buffer = io.StringIO()
    np.savetxt(buffer, np.column_stack([values[c] for c in columns]), delimiter=",", header=",".join(columns),
               comments="", fmt="%.17g")
    return buffer.getvalue().encode()


def _error_field(body):
    assert set(body) == {"error"} and set(body["error"]) == {"code", "message", "fields"}
    return body["error"]["fields"][0]["field"] if body["error"]["fields"] else None


@pytest.fixture(scope="module")
def api(tmp_path_factory):
    settings = Settings(zenoh_port=free_port(), http_port=free_port(), viser_port=free_port(), data_dir=tmp_path_factory.mktemp("var"),
                        ident_id="identb")
    with running(settings, ("ident", "ident identb ready"), ("backend", "backend ready")):
        yield f"http://127.0.0.1:{settings.http_port}"


@pytest.fixture(scope="module")
def records():
    return make_records()


def _until_ident(base, timeout_s=20.0):
    deadline = time.monotonic() + timeout_s
    while True:  # gossip needs a moment to join the backend to the ident service
        status, body = _call(base, "GET", "/api/datasets")
        if status == 200 or time.monotonic() > deadline:
            return status, body
        time.sleep(0.2)


@pytest.fixture(scope="module")
def uploaded(api, records):
    assert _until_ident(api)[0] == 200
    ids = {}
    for name in ("degenerated", "swept_sine", "validation"):
        status, body, headers = _upload(api, _csv(records[name]), f"{name}.csv", fs=records[name].fs, name=name)
        assert status == 201, body
        assert body["samples"] == records[name].n_samples and body["fs"] == records[name].fs and body["name"] == name
        assert headers["location"] == f"/api/datasets/{body['id']}"
        ids[name] = body["id"]
    return ids


def _wait_ready(base, model_id, timeout_s=300.0):
    deadline = time.monotonic() + timeout_s
    while True:
        status, body = _call(base, "GET", f"/api/models/{model_id}")
        assert status == 200, body
        assert body["status"] in ("queued", "running", "ready", "failed")
        if body["status"] in ("ready", "failed") or time.monotonic() > deadline:
            return body
        time.sleep(0.3)


def test_uploads_are_listed_and_readable(api, uploaded):
    status, body = _call(api, "GET", "/api/datasets")
    assert status == 200 and body["count"] == len(body["data"])
    assert set(uploaded.values()) <= {d["id"] for d in body["data"]}
    status, one = _call(api, "GET", f"/api/datasets/{uploaded['swept_sine']}")
    assert status == 200 and one["id"] == uploaded["swept_sine"] and one["name"] == "swept_sine"
    status, missing = _call(api, "GET", "/api/datasets/ds-000000000000")
    assert status == 404 and _error_field(missing) is None and missing["error"]["code"] == "not_found"


def test_bad_csv_names_the_column_and_stores_nothing(api, uploaded, records):
    _, before = _call(api, "GET", "/api/datasets")
    status, body, _ = _upload(api, _csv(records["degenerated"], columns=("t", "u")), "no_y.csv", fs=30000.0)
    assert status == 422 and body["error"]["code"] == "validation_error"
    assert _error_field(body) == "y"
    dataset = records["degenerated"]
    t = np.arange(dataset.n_samples) / dataset.fs
    t[10] += 0.3 / dataset.fs  # one jittered time stamp
    buffer = io.StringIO()
    np.savetxt(buffer, np.column_stack([t, dataset.u, dataset.y]), delimiter=",", header="t,u,y", comments="")
    status, body, _ = _upload(api, buffer.getvalue().encode(), "jitter.csv", fs=dataset.fs)
    assert status == 422 and _error_field(body) == "t"
    status, body, _ = _upload(api, _csv(dataset), "no_fs.csv")
    assert status == 422 and _error_field(body) == "fs"
    _, after = _call(api, "GET", "/api/datasets")
    assert after == before


def test_arx_model_becomes_ready_with_metrics(api, uploaded):
    status, body = _call(api, "POST", "/api/models", {"method": "arx", "datasets": {"sweep": uploaded["swept_sine"]},
                                                      "validation": uploaded["validation"]})
    assert status == 202 and body["status"] in ("queued", "running") and body["id"]
    model = _wait_ready(api, body["id"])
    assert model["status"] == "ready", model
    assert model["id"] == body["id"] and model["method"] == "arx"
    assert model["metrics"]["max_err_um"] > 0 and "rms_err_um" in model["metrics"]
    assert model["model"]
    status, listing = _call(api, "GET", "/api/models")
    assert status == 200 and listing["count"] == len(listing["data"])
    assert any(m["id"] == body["id"] and m["status"] == "ready" for m in listing["data"])


def test_sandwich_bw_fits_and_simulates_like_the_model(api, uploaded, records):
    request = {"method": "sandwich", "validation": uploaded["validation"], "options": {"family": "bw"},
               "datasets": {"degenerate": uploaded["degenerated"], "sweep": uploaded["swept_sine"]}}
    status, body = _call(api, "POST", "/api/models", request)
    assert status == 202, body
    model = _wait_ready(api, body["id"])
    assert model["status"] == "ready", model
    assert model["method"] == "sandwich" and model["error"] is None
    assert model["metrics"]["max_err_um"] < 0.05
    u = records["validation"].u[:3000]
    status, simulated = _call(api, "POST", f"/api/models/{body['id']}/simulate", {"u": u.tolist()})
    assert status == 200
    assert len(simulated["y"]) == len(u)
    np.testing.assert_allclose(simulated["y"], simulate_json(model["model"], u), rtol=0, atol=1e-12)


def test_simulate_rejects_bad_input_and_unready_models(api, uploaded):
    status, body = _call(api, "POST", "/api/models", {"method": "arx", "datasets": {"sweep": uploaded["swept_sine"]}})
    assert status == 202
    model_id = body["id"]
    status, queued = _call(api, "POST", f"/api/models/{model_id}/simulate", {"u": [1.0, 2.0]})
    if status != 200:  # the job may already be done on a fast machine
        assert status == 409 and queued["error"]["code"] == "not_ready"
    assert _wait_ready(api, model_id)["status"] == "ready"
    status, body = _call(api, "POST", f"/api/models/{model_id}/simulate", {"u": []})
    assert status == 422 and _error_field(body) == "u"
    request = urllib.request.Request(api + f"/api/models/{model_id}/simulate", data=b'{"u": [1.0, NaN]}',
                                     method="POST", headers={"Content-Type": "application/json"})
    status, body, _ = _send(request)
    assert status == 422 and _error_field(body) == "u"


def test_sandwich_without_degenerate_is_422(api, uploaded):
    status, body = _call(api, "POST", "/api/models", {"method": "sandwich", "datasets": {"sweep": uploaded["swept_sine"]}})
    assert status == 422 and _error_field(body) == "datasets.degenerate"
    status, body = _call(api, "POST", "/api/models", {"method": "arx", "datasets": {"sweep": "ds-000000000000"}})
    assert status == 422 and _error_field(body) == "datasets.sweep"
    status, body = _call(api, "POST", "/api/models", {"method": "sandwich", "options": {"family": "lugre"},
                                                      "datasets": {"degenerate": uploaded["degenerated"],
                                                                   "sweep": uploaded["swept_sine"]}})
    assert status == 422 and _error_field(body) == "options.family"


def test_unknown_model_is_404(api):
    for method, path, body in (("GET", "/api/models/job-000000000000", None),
                               ("POST", "/api/models/job-000000000000/simulate", {"u": [1.0]})):
        status, reply = _call(api, method, path, body)
        assert status == 404 and reply["error"]["code"] == "not_found"
