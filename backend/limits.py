"""Body size limits, enforced before a route parses anything (413 naming the limit).

A route that takes an array (a run spec's lists, a batch's runs, ``simulate``'s samples, a
dataset file) would otherwise read and decode whatever it is sent: a 180 MB ``simulate``
body cost the backend 1.2 GB of RSS. Every request body under ``/api/`` has a limit: the
default, or a route's own (``BODY_LIMITS``). A ``Content-Length`` above it is refused at
once; a chunked body is counted as it arrives and refused when it passes the limit.
"""

from __future__ import annotations

import json
import re
from typing import Any

from backend.config import BackendSettings

DEFAULT_BODY_LIMIT = 1 << 20  # a run spec, a batch, a preview request: JSON of at most 1 MiB
SIMULATE_BODY_LIMIT = 8 << 20  # POST /api/models/{id}/simulate: ~200,000 samples as JSON text
# Multipart framing and the form's other fields around a dataset file of max_upload_bytes.
UPLOAD_OVERHEAD = 64 << 10


class BodyTooLarge(Exception):
    pass


def body_limit(path: str, settings: BackendSettings) -> int:
    """The largest body ``path`` accepts, bytes."""
    if path == "/api/datasets":
        return settings.max_upload_bytes + UPLOAD_OVERHEAD
    if re.fullmatch(r"/api/models/[^/]+/simulate", path):
        return SIMULATE_BODY_LIMIT
    return DEFAULT_BODY_LIMIT


class BodyLimit:
    """ASGI middleware: refuse request bodies larger than :func:`body_limit` with 413."""

    def __init__(self, app: Any, *, settings: BackendSettings) -> None:
        self.app, self.settings = app, settings

    async def __call__(self, scope: dict, receive: Any, send: Any) -> None:
        if scope["type"] != "http" or not scope["path"].startswith("/api/"):
            await self.app(scope, receive, send)
            return
        limit = body_limit(scope["path"], self.settings)
        length = dict(scope.get("headers", ())).get(b"content-length")
        if length is not None and length.isdigit() and int(length) > limit:
            await _too_large(send, limit, int(length))
            return
        received = 0
        started = False

        async def counted_receive() -> dict:
            nonlocal received
            message = await receive()
            if message["type"] == "http.request":
                received += len(message.get("body", b""))
                if received > limit:
                    raise BodyTooLarge()
            return message

        async def tracked_send(message: dict) -> None:
            nonlocal started
            started = started or message["type"] == "http.response.start"
            await send(message)

        try:
            await self.app(scope, counted_receive, tracked_send)
        except BodyTooLarge:
            if started:
                raise
            await _too_large(send, limit, None)


async def _too_large(send: Any, limit: int, length: int | None) -> None:
    size = f"{length} bytes" if length is not None else "more bytes than that"
    message = f"body: {size}; this endpoint takes at most {limit} bytes"
    body = json.dumps({"error": {"code": "too_large", "message": message,
                                 "fields": [{"field": "body", "message": message, "limit": limit}]}}).encode()
    await send({"type": "http.response.start", "status": 413,
                "headers": [(b"content-type", b"application/json"), (b"content-length", str(len(body)).encode()),
                            (b"connection", b"close")]})
    await send({"type": "http.response.body", "body": body})
