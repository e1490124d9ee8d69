"""The tests' HTTP client of the backend (urllib: what a batch script without extra packages uses).

Importable from every test folder: pytest puts ``tests/`` on ``sys.path`` for its conftest.
"""

from __future__ import annotations

import http.client
import json
import time
import urllib.error
import urllib.request
from typing import Any

TERMINAL = ("succeeded", "failed", "aborted", "interrupted")  # a run's ends (docs/rest.md)


def request(base: str, method: str, path: str, body: Any = None, *, raw: bool = False,
            headers: dict[str, str] | None = None, timeout: float = 60.0) -> tuple[int, Any, dict[str, str]]:
    """(status, body, headers): the body decoded from JSON unless ``raw``; bytes bodies are sent as they are."""
    data = body if isinstance(body, bytes) else (json.dumps(body).encode() if body is not None else None)
    sent = {"Content-Type": "application/json"} if data is not None else {}
    http = urllib.request.Request(base + path, data=data, method=method, headers={**sent, **(headers or {})})
    try:
        with urllib.request.urlopen(http, timeout=timeout) as response:
            payload = response.read()
            return response.status, (payload if raw else json.loads(payload)), dict(response.headers)
    except urllib.error.HTTPError as error:
        return error.code, json.loads(error.read()), dict(error.headers)


def wait_for_run(base: str, run_id: str, timeout_s: float = 240.0, states: tuple[str, ...] = TERMINAL,
                 poll_s: float = 0.2) -> dict[str, Any]:
    """The run once its status is one of ``states`` (by default: it has ended); fails after ``timeout_s``."""
    deadline = time.monotonic() + timeout_s
    while True:
        status, run, _ = request(base, "GET", f"/api/runs/{run_id}")
        assert status == 200, run
        if run["status"] in states:
            return run
        assert time.monotonic() < deadline, f"run {run_id} still {run['status']} after {timeout_s} s"
        time.sleep(poll_s)


def announced_body(base: str, path: str, length: int) -> tuple[int, Any]:
    """POST only the headers of a ``length``-byte JSON body, none of it: (status, decoded reply). A body
    limit must be enforced on the Content-Length alone, at once."""
    host, port = base.removeprefix("http://").split(":")
    connection = http.client.HTTPConnection(host, int(port), timeout=30)
    try:
        connection.putrequest("POST", path)
        connection.putheader("Content-Type", "application/json")
        connection.putheader("Content-Length", str(length))
        connection.endheaders()
        response = connection.getresponse()
        return response.status, json.loads(response.read())
    finally:
        connection.close()
