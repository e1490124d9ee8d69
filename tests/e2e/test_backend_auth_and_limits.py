"""The backend's guards, on a real uvicorn process: the bearer token, CORS, upload size.

Tests bind only to 127.0.0.1, so the token is switched on with ``api_auth = "token"``
(the same check the backend applies by itself when it listens beyond loopback).
"""

from __future__ import annotations

import urllib.error
import urllib.request
import uuid

import pytest
from rest_client import request

from stack.launch import free_port, running
from stack.settings import Settings

pytestmark = pytest.mark.service

TOKEN = "lab-token-" + "x" * 24
UPLOAD_LIMIT = 1000


@pytest.fixture(scope="module")
def base(tmp_path_factory):
    settings = Settings(data_dir=tmp_path_factory.mktemp("var"), zenoh_port=free_port(), http_port=free_port(),
                        viser_port=free_port(), api_auth="token", api_token=TOKEN, max_upload_bytes=UPLOAD_LIMIT)
    with running(settings, ("backend", "backend ready")):
        yield f"http://127.0.0.1:{settings.http_port}"


def _pid_run():
    return {"kind": "tracking", "stage": "xt1",
            "axes": {"x": {"controller": {"type": "pid", "kp": 0.4}, "reference": {"type": "xt_reference"}}}}


def test_mutating_requests_need_the_token(base):
    status, body, headers = request(base, "POST", "/api/runs", _pid_run())
    assert status == 401 and body["error"]["code"] == "unauthorized" and headers["www-authenticate"] == "Bearer"
    assert body["error"]["fields"][0]["field"] == "Authorization"
    status, body, _ = request(base, "POST", "/api/runs", _pid_run(), headers={"Authorization": "Bearer wrong"})
    assert status == 401 and "not this backend's" in body["error"]["message"]
    # With the token the request gets past the guard: no stage xt1 runs here, so the spec is refused naming it.
    status, body, _ = request(base, "POST", "/api/runs", _pid_run(), headers={"Authorization": f"Bearer {TOKEN}"})
    assert status == 422 and body["error"]["fields"][0]["field"] == "stage"


def test_where_the_token_is_required_an_origin_is_no_substitute(base):
    # A non-browser client can write the console's Origin: with the token required it proves nothing.
    status, body, _ = request(base, "POST", "/api/runs", _pid_run(), headers={"Origin": base})
    assert status == 401 and body["error"]["fields"][0]["field"] == "Authorization", body
    status, body, _ = request(base, "POST", "/api/runs", _pid_run(), headers={"Origin": "http://evil.example"})
    assert status == 403 and body["error"]["fields"][0]["field"] == "Origin", body


def test_reads_stay_open_and_health_says_auth_is_on(base):
    status, health, _ = request(base, "GET", "/api/health")
    assert status == 200 and health["auth"] is True
    status, runs, _ = request(base, "GET", "/api/runs")
    assert status == 200 and runs["count"] == 0


def test_cors_allows_the_console_origin_only(base):
    def preflight(origin):
        http = urllib.request.Request(base + "/api/runs", method="OPTIONS", headers={
            "Origin": origin, "Access-Control-Request-Method": "POST",
            "Access-Control-Request-Headers": "authorization,content-type"})
        try:
            with urllib.request.urlopen(http, timeout=10) as response:
                return response.status, dict(response.headers)
        except urllib.error.HTTPError as error:
            return error.code, dict(error.headers)

    status, headers = preflight(base)
    assert status == 200 and headers["access-control-allow-origin"] == base
    status, headers = preflight("http://elsewhere.example")
    assert "access-control-allow-origin" not in {key.lower() for key in headers}


def test_an_oversized_upload_is_413_naming_the_file_and_the_limit(base):
    boundary = uuid.uuid4().hex
    body = (f"--{boundary}\r\nContent-Disposition: form-data; name=\"fs\"\r\n\r\n30000\r\n"
            f"--{boundary}\r\nContent-Disposition: form-data; name=\"file\"; filename=\"big.csv\"\r\n"
            f"Content-Type: text/csv\r\n\r\nu,y\r\n" + "1.0,2.0\r\n" * 500 + f"--{boundary}--\r\n").encode()
    status, error, _ = request(base, "POST", "/api/datasets", body, headers={
        "Content-Type": f"multipart/form-data; boundary={boundary}", "Authorization": f"Bearer {TOKEN}"})
    assert status == 413 and error["error"]["code"] == "too_large"
    assert error["error"]["fields"] == [{"field": "file", "message": f"larger than {UPLOAD_LIMIT} bytes",
                                         "limit": UPLOAD_LIMIT}]
