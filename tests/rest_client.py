"""The tests' HTTP client of the backend (urllib: what a batch script without extra packages uses).

Importable from every test folder: pytest puts ``tests/`` on ``sys.path`` for its conftest.
"""

from __future__ import annotations

import json
import urllib.error
import urllib.request
from typing import Any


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
