"""The backend refuses what a foreign web page can send it (backend/security.py), on a real stack.

A stage and the backend on free loopback ports, ``api_auth = "auto"`` (the default set-up
the attacks were tried on): a cross-site POST with ``text/plain``, one with a foreign
``Origin``, a DNS-rebinding ``Host``, a WebSocket from a foreign page — each refused and
no run queued. The console's own origin, a script without ``Origin`` and the bearer token
still work.
"""

from __future__ import annotations

import base64
import importlib
import json
import os
import pkgutil
import socket
import urllib.error
import urllib.request
from pathlib import Path

import pytest
from rest_client import request
from starlette.routing import WebSocketRoute
from websockets.exceptions import InvalidStatus
from websockets.sync.client import connect

import backend.routes
from backend.auth import TOKEN_FILE
from stack.launch import free_port, running
from stack.settings import Settings

pytestmark = pytest.mark.service


@pytest.fixture(scope="module")
def stack(tmp_path_factory):
    settings = Settings(data_dir=tmp_path_factory.mktemp("var"), zenoh_port=free_port(), http_port=free_port(),
                        viser_port=free_port(), extra_stages=[])
    with running(settings, ("stage", f"stage {settings.stage_id} ready"), ("backend", "backend ready")):
        yield settings, f"http://127.0.0.1:{settings.http_port}"


def _pid_run(n_samples=600):
    return {"kind": "tracking", "stage": "xt1",
            "axes": {"x": {"controller": {"type": "pid", "kp": 0.39, "ki": 0.12, "kd": 0.31},
                           "reference": {"type": "xt_reference", "params": {"n_samples": n_samples}},
                           "initial_offset_um": 3.0}}}


def _raw(base, method, path, data: bytes | None, headers: dict[str, str]):
    http = urllib.request.Request(base + path, data=data, method=method, headers=headers)
    try:
        with urllib.request.urlopen(http, timeout=30) as response:
            return response.status, json.loads(response.read() or b"null"), dict(response.headers)
    except urllib.error.HTTPError as error:
        return error.code, json.loads(error.read()), dict(error.headers)


def _run_count(base):
    status, runs, _ = request(base, "GET", "/api/runs")
    assert status == 200
    return runs["count"]


def test_a_cross_site_text_plain_post_is_refused_and_queues_nothing(stack):
    _, base = stack
    before = _run_count(base)
    body = json.dumps(_pid_run()).encode()
    status, error, _ = _raw(base, "POST", "/api/runs", body,
                            {"Content-Type": "text/plain", "Origin": "http://evil.example"})
    assert status == 415 and error["error"]["fields"][0]["field"] == "Content-Type", error
    # The same page may not send JSON either: its Origin is not the console's.
    status, error, _ = _raw(base, "POST", "/api/runs", body,
                            {"Content-Type": "application/json", "Origin": "http://evil.example"})
    assert status == 403 and error["error"]["code"] == "forbidden" and error["error"]["fields"][0]["field"] == "Origin"
    # Nor abort a run, which needs no body.
    status, error, _ = _raw(base, "POST", "/api/runs/run-000000000000/abort", None, {"Origin": "http://evil.example"})
    assert status == 403, error
    assert _run_count(base) == before


def test_a_rebound_host_name_is_refused_for_reads_and_writes(stack):
    _, base = stack
    before = _run_count(base)
    status, error, _ = _raw(base, "GET", "/api/runs", None, {"Host": "attacker.example"})
    assert status == 421 and error["error"]["fields"][0]["field"] == "Host", error
    port = base.rsplit(":", 1)[1]
    origin = f"http://attacker.example:{port}"  # same-origin for the page after rebinding
    status, error, _ = _raw(base, "POST", "/api/runs", json.dumps(_pid_run()).encode(),
                            {"Host": f"attacker.example:{port}", "Origin": origin, "Content-Type": "application/json"})
    assert status == 421, error
    status, _, _ = _raw(base, "GET", "/", None, {"Host": "attacker.example"})
    assert status == 421
    assert _run_count(base) == before


def test_the_console_origin_a_script_and_the_token_are_accepted(stack):
    settings, base = stack
    status, accepted, _ = request(base, "POST", "/api/runs", _pid_run(), headers={"Origin": base})
    assert status == 201, accepted
    status, accepted, _ = request(base, "POST", "/api/runs", _pid_run())  # a script: no Origin at all
    assert status == 201, accepted
    token = (Path(settings.data_dir) / TOKEN_FILE).read_text().strip()
    assert (Path(settings.data_dir) / TOKEN_FILE).stat().st_mode & 0o777 == 0o600
    status, accepted, _ = request(base, "POST", "/api/runs", _pid_run(),
                                  headers={"Origin": "http://elsewhere.example", "Authorization": f"Bearer {token}"})
    assert status == 201, accepted
    status, error, _ = request(base, "POST", "/api/runs", _pid_run(), headers={"Authorization": "Bearer wrong"})
    assert status == 401 and error["error"]["code"] == "unauthorized"


def _websocket_paths() -> list[str]:
    """Every WebSocket route of the backend's routers (backend/app.py mounts each under /api)."""
    paths = []
    for module in pkgutil.iter_modules(backend.routes.__path__):
        router = getattr(importlib.import_module(f"backend.routes.{module.name}"), "router", None)
        paths += [f"/api{route.path}" for route in getattr(router, "routes", ()) if isinstance(route, WebSocketRoute)]
    return sorted(paths)


def _handshake(port: int, path: str, host: str, origin: str | None = None) -> tuple[int, bytes]:
    """A WebSocket upgrade to 127.0.0.1:``port`` whose bytes we write ourselves, so it carries exactly one
    ``Host`` (and ``Origin``, if given): (the reply's status, the reply's head and what came with it)."""
    lines = [f"GET {path} HTTP/1.1", f"Host: {host}", "Upgrade: websocket", "Connection: Upgrade",
             f"Sec-WebSocket-Key: {base64.b64encode(os.urandom(16)).decode()}", "Sec-WebSocket-Version: 13"]
    if origin is not None:
        lines.append(f"Origin: {origin}")
    with socket.create_connection(("127.0.0.1", port), timeout=10) as connection:
        connection.sendall(("\r\n".join(lines) + "\r\n\r\n").encode())
        reply = b""
        while b"\r\n\r\n" not in reply:
            chunk = connection.recv(4096)
            if not chunk:
                break
            reply += chunk
    head = reply.split(b"\r\n", 1)[0].split()
    assert len(head) >= 2 and head[0].startswith(b"HTTP/1."), reply
    return int(head[1]), reply


def test_websockets_from_a_rebound_host_name_are_refused(stack):
    """DNS rebinding against every WebSocket: the page's name re-pointed at 127.0.0.1, so the
    browser sends ``Host: attacker.example:<port>`` (once) and its own origin, which matches it."""
    _, base = stack
    port = int(base.rsplit(":", 1)[1])
    status, run, _ = request(base, "POST", "/api/runs", _pid_run(300))
    assert status == 201, run
    paths = _websocket_paths()
    assert {"/api/events", "/api/runs/{run_id}/live"} <= set(paths), paths
    for route in paths:
        path = route.replace("{run_id}", run["id"])
        rebound = f"attacker.example:{port}"
        for origin in (f"http://{rebound}", None):
            status, reply = _handshake(port, path, rebound, origin)
            assert status == 421, (path, origin, reply)  # the guard's answer to a Host it does not serve
            assert b"misdirected_request" in reply, reply
        # The positive control: the same handshake, addressed by a loopback name, from the console's page.
        for own in (f"127.0.0.1:{port}", f"localhost:{port}"):
            status, reply = _handshake(port, path, own, f"http://{own}")
            assert status == 101, (path, own, reply)
        status, reply = _handshake(port, path, f"127.0.0.1:{port}", "http://evil.example")
        assert status == 403 and b"forbidden" in reply, (path, reply)


def test_websockets_from_a_foreign_page_are_refused(stack):
    _, base = stack
    ws = base.replace("http://", "ws://") + "/api/events"
    with pytest.raises(InvalidStatus) as refused:
        connect(ws, origin="http://evil.example", open_timeout=10).close()
    assert refused.value.response.status_code == 403
    port = base.rsplit(":", 1)[1]
    # websockets takes the Host from the URI and connects over ``sock``: exactly one Host, the rebound name.
    with pytest.raises(InvalidStatus) as refused:
        connect(f"ws://attacker.example:{port}/api/events", sock=socket.create_connection(("127.0.0.1", int(port))),
                proxy=None, open_timeout=10).close()
    assert refused.value.response.status_code == 421
    with connect(ws, origin=base, open_timeout=10) as own:  # the console's own page
        assert own.request.headers.get_all("Host") == [base.removeprefix("http://")]
        own.ping().wait(10)
    with connect(ws, open_timeout=10) as script:  # no browser, no Origin
        script.ping().wait(10)
