"""Serving and calling JSON request/reply over Zenoh queryables, one worker thread per key.

A handler returns a pydantic model or a dict (sent as JSON) or raises
:class:`RequestError` (sent with ``reply_err`` as an :class:`ErrorReply`).
"""

from __future__ import annotations

import json
import logging
import threading
from typing import Any, Callable

import zenoh
from pydantic import BaseModel, ValidationError

from services.bus.messages import ErrorReply

log = logging.getLogger("piezolab.bus")
JSON = zenoh.Encoding.APPLICATION_JSON
BINARY = zenoh.Encoding.APPLICATION_OCTET_STREAM


class RequestError(Exception):
    """Raised by handlers; becomes an :class:`ErrorReply`."""

    def __init__(self, code: str, message: str, field: str | None = None, limit: float | str | None = None) -> None:
        super().__init__(message)
        self.reply = ErrorReply(code=code, message=message, field=field, limit=limit)


class RemoteError(RuntimeError):
    """An error reply received from a service."""

    def __init__(self, reply: ErrorReply) -> None:
        super().__init__(f"{reply.code}: {reply.message}")
        self.code, self.field, self.limit, self.reply = reply.code, reply.field, reply.limit, reply


def invalid(error: ValidationError, prefix: str = "") -> RequestError:
    """A pydantic validation error as an ``invalid`` reply naming the first bad field."""
    first = error.errors()[0]
    field = ".".join(str(part) for part in (prefix, *first["loc"]) if part != "") or None
    context = first.get("ctx") or {}
    limit = next((context[name] for name in ("gt", "ge", "lt", "le", "max_length", "min_length") if name in context), None)
    return RequestError("invalid", f"{field}: {first['msg']}" if field else first["msg"], field=field,
                        limit=limit if isinstance(limit, (int, float, str)) else None)


def parse(query: zenoh.Query, model: type[BaseModel]) -> Any:
    """The query's JSON payload validated by ``model`` (an empty payload is ``{}``)."""
    raw = query.payload.to_bytes() if query.payload is not None else b""
    try:
        return model.model_validate_json(raw or b"{}")
    except ValidationError as error:
        raise invalid(error) from None


def serve(session: zenoh.Session, key: str, handler: Callable[[zenoh.Query], Any]) -> tuple[Any, threading.Thread]:
    """Declare a queryable on ``key`` served by its own thread; returns (queryable, thread)."""
    queryable = session.declare_queryable(key)

    def loop() -> None:
        for query in queryable:
            handle(query, key, handler)

    thread = threading.Thread(target=loop, name=f"serve {key}", daemon=True)
    thread.start()
    return queryable, thread


def handle(query: zenoh.Query, key: str, handler: Callable[[zenoh.Query], Any]) -> None:
    """Run one handler: reply its result as JSON (bytes as they are), or its :class:`RequestError`; always finalise the query."""
    try:
        result = handler(query)
        if isinstance(result, bytes):
            query.reply(key, result, encoding=BINARY)
        elif result is not None:
            body = result.model_dump_json() if isinstance(result, BaseModel) else json.dumps(result)
            query.reply(key, body, encoding=JSON)
    except RequestError as error:
        query.reply_err(error.reply.model_dump_json(exclude_none=True), encoding=JSON)
    except Exception as error:  # a bug must not kill the serving thread
        log.exception("%s failed", key)
        reply = ErrorReply(code="internal", message=f"{type(error).__name__}: {error}")
        query.reply_err(reply.model_dump_json(exclude_none=True), encoding=JSON)
    finally:
        query.drop()


def call(session: zenoh.Session, key: str, request: BaseModel | dict | None = None, *, payload: bytes | None = None,
         attachment: bytes | None = None, timeout_s: float = 10.0, raw: bool = False) -> Any:
    """Send one request and return the decoded JSON reply (``raw``: the reply's bytes); raise :class:`RemoteError` on an error reply."""
    if payload is None:
        if isinstance(request, BaseModel):
            payload = request.model_dump_json(exclude_none=True).encode()
        else:
            payload = json.dumps(request or {}).encode()
    for reply in session.get(key, payload=payload, attachment=attachment, timeout=timeout_s):
        if reply.ok is None:
            raise RemoteError(error_from(reply.err.payload.to_bytes()))
        data = reply.ok.payload.to_bytes()
        return data if raw else json.loads(data)
    raise RemoteError(ErrorReply(code="not_found", message=f"no service answered {key} within {timeout_s} s"))


def error_from(payload: bytes) -> ErrorReply:
    try:
        return ErrorReply.model_validate_json(payload)
    except ValueError:
        return ErrorReply(code="internal", message=payload.decode(errors="replace"))
