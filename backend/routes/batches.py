"""``/api/batches``: several runs at once, from JSON or from an ``experiments/*.toml`` document."""

from __future__ import annotations

import json
import tomllib
from collections.abc import Awaitable, Callable
from typing import Annotated, Any

import anyio
from fastapi import APIRouter, Body, Request, Response
from fastapi.routing import APIRoute

from backend.deps import RunsDep
from backend.errors import ApiError, ErrorBody, NotFound
from backend.runs.manager import public_run
from backend.runs.plan import invalid
from backend.runs.schemas import TERMINAL_STATUSES, BatchAccepted, BatchCreate, BatchesPublic, BatchPublic

MAX_BATCH_BYTES = 1 << 20
TOML_TYPES = ("application/toml", "text/toml")


async def _body(request: Request) -> dict[str, Any]:
    raw = await request.body()
    if len(raw) > MAX_BATCH_BYTES:
        raise ApiError(413, "too_large", f"body: {len(raw)} bytes; a batch spec is at most {MAX_BATCH_BYTES} bytes")
    content_type = request.headers.get("content-type", "").split(";")[0].strip()
    try:
        if content_type in TOML_TYPES:
            return tomllib.loads(raw.decode())
        return json.loads(raw)
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as error:
        raise invalid("body", f"not a TOML document: {error}") from None
    except json.JSONDecodeError as error:
        raise invalid("body", f"not JSON ({error}); send TOML as application/toml") from None


def batch_public(runs, batch: dict[str, Any]) -> BatchPublic:
    members = [public_run(run) for run in runs.store.runs(batch=batch["id"], oldest_first=True)]
    statuses = {run["status"] for run in members}
    status = ("running" if statuses - set(TERMINAL_STATUSES)
              else "succeeded" if statuses <= {"succeeded"} else "failed")
    return BatchPublic(id=batch["id"], name=batch["name"], description=batch["description"], status=status,
                       created=batch["created"], runs=members)


class _ParsedBody(Request):
    """The request with its body already parsed (JSON or TOML), presented to FastAPI as that document
    in JSON; ``json()`` is the document itself, as parsed (TOML's dates stay dates, for the 422)."""

    def __init__(self, request: Request, document: Any) -> None:
        headers = [(key, value) for key, value in request.scope["headers"] if key != b"content-type"]
        super().__init__({**request.scope, "headers": [*headers, (b"content-type", b"application/json")]},
                         request.receive)
        self._document = document

    async def body(self) -> bytes:
        # Never empty (FastAPI reads no body from empty bytes): an empty TOML document is {}.
        return json.dumps(self._document, default=str).encode()

    async def json(self) -> Any:
        return self._document


class BatchBodyRoute(APIRoute):
    """``POST /api/batches`` takes the same document as JSON or TOML (experiments/*.toml).

    The body is read and parsed here, as it always was (at most ``MAX_BATCH_BYTES``; an
    undecodable one is 422 on ``body``, saying which format was expected); FastAPI then
    validates the document against the route's typed body (``BatchCreate``), whatever it was
    sent as, so the 422 names the field (``runs.1.stage``) and the OpenAPI schema is the model's.
    """

    def get_route_handler(self) -> Callable[[Request], Awaitable[Response]]:
        handle = super().get_route_handler()

        async def parsed_handler(request: Request) -> Response:
            if request.method == "POST":
                document = await _body(request)
                request = _ParsedBody(request, document)
            return await handle(request)

        return parsed_handler


router = APIRouter(prefix="/batches", tags=["batches"], route_class=BatchBodyRoute)


@router.post("", response_model=BatchAccepted, status_code=201,
             responses={413: {"model": ErrorBody, "description": "The body is larger than a batch spec may be"}},
             # The JSON body's schema is the typed parameter's; TOML is the same document as text.
             openapi_extra={"requestBody": {"content": {"application/toml": {"schema": {
                 "type": "string", "description": "The same document as TOML (experiments/*.toml)",
                 "contentMediaType": "application/toml"}}}}})
async def create_batch(batch: Annotated[BatchCreate, Body()], request: Request, response: Response,
                       runs: RunsDep) -> dict[str, Any]:
    """Check every run, then queue them in order (runs on one stage run in the batch's order)."""
    # ``batch``: the document's shape, validated by FastAPI before this runs (its 422 names the
    # field). The manager checks the document as it was sent, since the runs' specs are its JSON
    # (a NaN in a controller stays a NaN, refused naming its field, as before); it talks to the
    # bus (blocking), so it runs off the event loop.
    accepted = await anyio.to_thread.run_sync(runs.submit_batch, await request.json())
    response.headers["Location"] = f"/api/batches/{accepted['id']}"
    return accepted


@router.get("", response_model=BatchesPublic)
def read_batches(runs: RunsDep) -> BatchesPublic:
    data = [batch_public(runs, batch) for batch in runs.store.batches()]
    return BatchesPublic(data=data, count=len(data))


@router.get("/{batch_id}", response_model=BatchPublic)
def read_batch(batch_id: str, runs: RunsDep) -> BatchPublic:
    batch = runs.store.batch(batch_id)
    if batch is None:
        raise NotFound(f"batch {batch_id!r} not found")
    return batch_public(runs, batch)
