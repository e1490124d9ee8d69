"""``POST /api/stages/{id}/halt``: STOP, in Bluesky's sense of halt (docs/rest.md, "STOP, abort, halt").

Abort (``POST /api/runs/{id}/abort``) ends one run now and keeps what it recorded. Halt
is about the stage: it goes to its safe state now, whatever runs on it, and the run of
this backend running on it ends ``aborted`` (reason ``halted``), its record kept as an
abort keeps it. The console's STOP button in the header is a halt.
"""

from __future__ import annotations

from fastapi import APIRouter
from pydantic import BaseModel, Field

from backend.deps import RunsDep, SessionDep
from backend.errors import NotFound
from services.bus.keys import check_id
from services.bus.rpc import RemoteError
from services.stage.client import list_stages

router = APIRouter(prefix="/stages", tags=["stages"])


class HaltPublic(BaseModel):
    stage: str
    run: str | None = Field(None, description="The run that was running on the stage and ends aborted (halted).")


@router.post("/{stage_id}/halt", response_model=HaltPublic)
def halt_stage(stage_id: str, session: SessionDep, runs: RunsDep) -> HaltPublic:
    """Send the stage to its safe state now; end the run on it (``aborted``, reason ``halted``)."""
    try:
        check_id(stage_id)
    except ValueError:
        raise NotFound(f"no stage {stage_id!r} on the bus") from None
    if stage_id not in list_stages(session, timeout_s=1.0):
        raise NotFound(f"no stage {stage_id!r} on the bus")
    try:
        run = runs.halt(stage_id)
    except RemoteError as error:
        raise NotFound(f"stage {stage_id!r} did not answer the halt: {error}") from None
    return HaltPublic(stage=stage_id, run=run)
