"""One error body for every error the API returns.

    {"error": {"code": "...", "message": "...", "fields": [{"field": "params.m_A", "message": "...", "limit": 0.006}]}}

422 for request validation and for signal validation (field paths like the request body's),
404 for what is absent, 409 reserved for a busy stage or a transition that is not allowed.
"""

from __future__ import annotations

from typing import Any

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from pydantic import BaseModel
from starlette.exceptions import HTTPException as StarletteHTTPException

from piezolab.signals import SignalValidationError
from services.bus.rpc import RemoteError

# Fields of a signal request that are not parameters: their paths stay as they are.
_REQUEST_FIELDS = {"type", "fs", "stage", "axis", "max_points"}
_STATUS_CODES = {400: "bad_request", 404: "not_found", 405: "method_not_allowed", 409: "busy", 422: "validation_error"}
# Error replies of a service on the bus (services/bus/rpc.py) -> (HTTP status, API code).
REMOTE_STATUSES = {"invalid": (422, "validation_error"), "not_found": (404, "not_found"), "busy": (409, "busy")}
_NO_ANSWER = "no service answered"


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
    404: {"model": ErrorBody, "description": "Not found"},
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


def _location(loc: tuple[Any, ...]) -> str:
    # ("body", "params", "m_A") -> "params.m_A"; ("query", "max_points") -> "max_points"
    parts = [str(part) for part in loc]
    if parts and parts[0] in ("body", "query", "path", "header", "cookie"):
        parts = parts[1:]
    return ".".join(parts) or "body"


async def _api_error(_: Request, error: ApiError) -> JSONResponse:
    return _response(error.status_code, error.code, error.message, error.fields)


async def _request_validation(_: Request, error: RequestValidationError) -> JSONResponse:
    fields = [FieldErrorBody(field=_location(e["loc"]), message=e["msg"]) for e in error.errors()]
    message = "; ".join(f"{f.field}: {f.message}" for f in fields)
    return _response(422, "validation_error", message, fields)


async def _signal_validation(_: Request, error: SignalValidationError) -> JSONResponse:
    return await _api_error(_, signal_error(error))


async def _http_error(_: Request, error: StarletteHTTPException) -> JSONResponse:
    return _response(error.status_code, _STATUS_CODES.get(error.status_code, "http_error"), str(error.detail))


def install_error_handlers(app: FastAPI) -> None:
    app.add_exception_handler(ApiError, _api_error)
    app.add_exception_handler(RequestValidationError, _request_validation)
    app.add_exception_handler(SignalValidationError, _signal_validation)
    app.add_exception_handler(StarletteHTTPException, _http_error)
