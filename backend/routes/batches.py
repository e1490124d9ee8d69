"""``/api/batches``: several runs at once, from JSON or from an ``experiments/*.toml`` document."""

from __future__ import annotations

import json
import tomllib
from typing import Any

import anyio
from fastapi import APIRouter, Request, Response
from pydantic import TypeAdapter

from backend.deps import RunsDep
from backend.errors import ApiError, ErrorBody, NotFound
from backend.runs.manager import public_run
from backend.runs.plan import invalid
from backend.runs.schemas import TERMINAL_STATUSES, BatchAccepted, BatchCreate, BatchesPublic, BatchPublic

router = APIRouter(prefix="/batches", tags=["batches"])
MAX_BATCH_BYTES = 1 << 20


async def _body(request: Request) -> dict[str, Any]:
    raw = await request.body()
    if len(raw) > MAX_BATCH_BYTES:
        raise ApiError(413, "too_large", f"body: {len(raw)} bytes; a batch spec is at most {MAX_BATCH_BYTES} bytes")
    content_type = request.headers.get("content-type", "").split(";")[0].strip()
    try:
        if content_type in ("application/toml", "text/toml"):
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


# The body's schema, from the model the manager validates it with (TOML is the same document).
# Its definitions (the run specs) go into the OpenAPI components: see ``openapi_components``.
_BATCH_SCHEMA = TypeAdapter(BatchCreate).json_schema(ref_template="#/components/schemas/{model}")
BATCH_BODY_COMPONENTS: dict[str, Any] = {"BatchCreate": {k: v for k, v in _BATCH_SCHEMA.items() if k != "$defs"},
                                         **_BATCH_SCHEMA.get("$defs", {})}
_BATCH_REF = {"$ref": "#/components/schemas/BatchCreate"}


@router.post("", response_model=BatchAccepted, status_code=201,
             responses={413: {"model": ErrorBody, "description": "The body is larger than a batch spec may be"}},
             openapi_extra={"requestBody": {"content": {
                 "application/json": {"schema": _BATCH_REF},
                 "application/toml": {"schema": {"type": "string", "description": "The same document as TOML "
                                                 "(experiments/*.toml)", "contentMediaType": "application/toml"}}},
                 "required": True}})
async def create_batch(request: Request, response: Response, runs: RunsDep) -> dict[str, Any]:
    """Check every run, then queue them in order (runs on one stage run in the batch's order)."""
    body = await _body(request)
    # The manager talks to the bus (blocking): keep it off the event loop.
    accepted = await anyio.to_thread.run_sync(runs.submit_batch, body)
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
