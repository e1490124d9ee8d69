"""One error body for every error the API returns.

    {"error": {"code": "...", "message": "...", "fields": [{"field": "params.m_A", "message": "...", "limit": 0.006}]}}

422 for request validation and for signal validation (field paths like the request body's),
404 for what is absent, 409 reserved for a busy stage or a transition that is not allowed.
"""

from __future__ import annotations

import logging
import re
import secrets
from typing import Any

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from pydantic import BaseModel
from starlette.exceptions import HTTPException as StarletteHTTPException
from starlette.routing import Match

from piezolab.signals import SignalValidationError
from services.bus.rpc import RemoteError

# Fields of a signal request that are not parameters: their paths stay as they are.
_REQUEST_FIELDS = {"type", "fs", "stage", "axis", "max_points"}
_STATUS_CODES = {400: "validation_error", 404: "not_found", 405: "method_not_allowed", 409: "busy",
                 422: "validation_error"}
# Error replies of a service on the bus (services/bus/rpc.py) -> (HTTP status, API code).
REMOTE_STATUSES = {"invalid": (422, "validation_error"), "not_found": (404, "not_found"), "busy": (409, "busy")}
_NO_ANSWER = "no service answered"
log = logging.getLogger(__name__)


class FieldErrorBody(BaseModel):
    field: str
    message: str
    limit: float | str | None = None


class ErrorDetail(BaseModel):
    code: str
    message: str
    fields: list[FieldErrorBody] = []


class ErrorBody(BaseModel):
    """The shape of every error response (documented in OpenAPI through ``ERROR_RESPONSES``)."""

    error: ErrorDetail


class ApiError(Exception):
    """An error a route raises on purpose; rendered as :class:`ErrorBody`."""

    def __init__(self, status_code: int, code: str, message: str, fields: list[FieldErrorBody] | None = None) -> None:
        super().__init__(message)
        self.status_code, self.code, self.message, self.fields = status_code, code, message, fields or []


class NotFound(ApiError):
    def __init__(self, message: str) -> None:
        super().__init__(404, "not_found", message)


class Busy(ApiError):
    """409: the stage is running something or leased to someone else (used by the run endpoints)."""

    def __init__(self, message: str) -> None:
        super().__init__(409, "busy", message)


ERROR_RESPONSES: dict[int | str, dict[str, Any]] = {
    401: {"model": ErrorBody, "description": "A bearer token is needed (or the one given is not this backend's)"},
    403: {"model": ErrorBody, "description": "A mutating request from an origin that is not the console's"},
    404: {"model": ErrorBody, "description": "Not found"},
    413: {"model": ErrorBody, "description": "The body is larger than the endpoint takes"},
    415: {"model": ErrorBody, "description": "The body's content type is not one the endpoint takes"},
    421: {"model": ErrorBody, "description": "The Host header names no host this backend serves"},
    422: {"model": ErrorBody, "description": "Invalid request (fields name the paths)"},
}


def remote_error(error: RemoteError) -> ApiError:
    """A service's error reply as an API error: invalid -> 422 naming its field, not_found -> 404, busy -> 409.

    A query nobody answered (the service is not on the bus) is 503; any other code is 502.
    """
    if error.code == "not_found" and error.field is None and str(error.reply.message).startswith(_NO_ANSWER):
        return ApiError(503, "unavailable", error.reply.message)
    status, code = REMOTE_STATUSES.get(error.code, (502, "upstream_error"))
    fields = [FieldErrorBody(field=error.field, message=error.reply.message, limit=error.limit)] if error.field else []
    return ApiError(status, code, error.reply.message, fields)


def _response(status_code: int, code: str, message: str, fields: list[FieldErrorBody] = ()) -> JSONResponse:
    body = ErrorBody(error=ErrorDetail(code=code, message=message, fields=list(fields)))
    return JSONResponse(body.model_dump(mode="json"), status_code=status_code)


def signal_field_path(field: str) -> str:
    """``m_A`` -> ``params.m_A``; request-level fields (``type``, ``fs``) keep their name."""
    return field if field in _REQUEST_FIELDS or field.startswith("params") else f"params.{field}"


def signal_error(error: SignalValidationError) -> ApiError:
    fields = [FieldErrorBody(field=signal_field_path(e.field), message=e.message, limit=e.limit) for e in error.errors]
    message = "; ".join(f"{f.field}: {f.message}" for f in fields) or str(error)
    return ApiError(422, "validation_error", message, fields)


# The tags of the run specs' discriminated union: pydantic puts the chosen one in an error's
# location ("body", "tracking", "axes", …); the body has no such level, so the path drops it.
_UNION_TAGS = {"identification", "tracking"}


def _location(loc: tuple[Any, ...]) -> str:
    # ("body", "params", "m_A") -> "params.m_A"; ("query", "max_points") -> "max_points"
    parts = [str(part) for part in loc]
    if parts and parts[0] in ("body", "query", "path", "header", "cookie"):
        parts = parts[1:]
    if parts and parts[0] in _UNION_TAGS:
        parts = parts[1:]
    if len(parts) > 2 and parts[0] == "runs" and parts[1].isdigit() and parts[2] in _UNION_TAGS:
        del parts[2]
    return ".".join(parts) or "body"


async def _api_error(_: Request, error: ApiError) -> JSONResponse:
    return _response(error.status_code, error.code, error.message, error.fields)


# A check over several fields (a model validator) names its field at the start of its message.
_NAMED = re.compile(r"^Value error, ([A-Za-z_][A-Za-z0-9_]*(?:\.[A-Za-z0-9_]+)*): (.+)$", re.S)


def _field_and_message(e: dict[str, Any]) -> tuple[str, str]:
    location, message = _location(e["loc"]), e["msg"]
    at_model = location == "body" or re.fullmatch(r"runs\.\d+", location) is not None  # not a field's own check
    named = _NAMED.match(message) if at_model and e.get("type") == "value_error" else None
    if named is None:
        return location, message
    prefix = "" if location == "body" else f"{location}."
    return prefix + named.group(1), named.group(2)


async def _request_validation(_: Request, error: RequestValidationError) -> JSONResponse:
    fields = [FieldErrorBody(field=field, message=message)
              for field, message in (_field_and_message(e) for e in error.errors())]
    message = "; ".join(f"{f.field}: {f.message}" for f in fields)
    return _response(422, "validation_error", message, fields)


async def _signal_validation(_: Request, error: SignalValidationError) -> JSONResponse:
    return await _api_error(_, signal_error(error))


async def _http_error(request: Request, error: StarletteHTTPException) -> JSONResponse:
    # 400 is what FastAPI raises for a body it cannot decode at all: an invalid request, 422
    # like every other (the body names no field, so the field is "body").
    status = 422 if error.status_code == 400 else error.status_code
    fields = [FieldErrorBody(field="body", message=str(error.detail))] if status == 422 else []
    response = _response(status, _STATUS_CODES.get(status, "http_error"), str(error.detail), fields)
    response.headers.update(error.headers or {})
    if status == 405:
        response.headers["Allow"] = ", ".join(allowed_methods(request))
    return response


_METHODS = ("GET", "HEAD", "POST", "PUT", "PATCH", "DELETE", "OPTIONS")


def allowed_methods(request: Request) -> list[str]:
    """Every method the path answers (RFC 9110's ``Allow``), as the OpenAPI document lists them.

    Starlette's own 405 names the methods of the first route whose path matched, which is
    one of several when GET and POST of a path are different routes. Of the documented path
    templates that match, the most concrete one (fewest ``{parameters}``) is the path:
    OpenAPI matches ``/api/runs/check`` before ``/api/runs/{run_id}``, so a GET there is not
    "allowed" because the run lookup's template happens to match the word "check". A path
    the document does not list (the console's files) gets the methods its routes match.
    """
    documented = [(template, methods) for template, pattern, methods in _documented_paths(request.app)
                  if pattern.fullmatch(request.url.path)]
    if documented:
        _, methods = min(documented, key=lambda entry: entry[0].count("{"))
        return [method for method in _METHODS if method in methods]
    allowed = []
    for method in _METHODS:
        scope = {**request.scope, "method": method}
        if any(route.matches(scope)[0] == Match.FULL for route in request.app.router.routes):
            allowed.append(method)
    return allowed


def _documented_paths(app) -> list[tuple[str, re.Pattern[str], frozenset[str]]]:
    """Each OpenAPI path template of ``app``: the pattern of the paths it matches, its methods."""
    cached = getattr(app.state, "documented_paths", None)
    if cached is None:
        cached = [(template, re.compile(re.sub(r"\\\{[^}]*\\\}", "[^/]+", re.escape(template))),
                   frozenset(method.upper() for method in operations))
                  for template, operations in app.openapi()["paths"].items()]
        app.state.documented_paths = cached
    return cached


class UnexpectedErrors:
    """ASGI middleware: any exception a route lets escape becomes the one error body (500).

    The traceback goes to the backend's log under a request id that the reply names (and
    sends as ``X-Request-Id``), so a user's report can be matched to it; the reply is a
    complete JSON response, so the connection stays usable for the client's next request.
    """

    def __init__(self, app) -> None:
        self.app = app

    async def __call__(self, scope, receive, send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        started = False

        async def tracked_send(message) -> None:
            nonlocal started
            if message["type"] == "http.response.start":
                started = True
            await send(message)

        try:
            await self.app(scope, receive, tracked_send)
        except Exception:
            request_id = secrets.token_hex(8)
            log.exception("request %s %s %s failed", request_id, scope.get("method"), scope.get("path"))
            if started:  # too late for an error body: let the server cut the response
                raise
            response = _response(500, "internal_error", f"the backend failed on this request (request id "
                                 f"{request_id}; its log has the details)")
            response.headers["X-Request-Id"] = request_id
            await response(scope, receive, send)


def install_error_handlers(app: FastAPI) -> None:
    app.add_middleware(UnexpectedErrors)
    app.add_exception_handler(ApiError, _api_error)
    app.add_exception_handler(RequestValidationError, _request_validation)
    app.add_exception_handler(SignalValidationError, _signal_validation)
    app.add_exception_handler(StarletteHTTPException, _http_error)
