"""``/api/stages``: the stages on the bus, with their info and whether they are busy."""

from __future__ import annotations

import zenoh
from fastapi import APIRouter
from pydantic import BaseModel, Field

from backend.deps import RunsDep, SessionDep, SettingsDep
from backend.runs.manager import RunManager
from backend.errors import NotFound
from services.bus.keys import check_id
from services.bus.messages import StageInfo
from services.bus.rpc import RemoteError
from services.stage.client import StageClient, list_stages

router = APIRouter(prefix="/stages", tags=["stages"])

# Queries of a listing: short, so one silent stage does not stall the page.
LIST_TIMEOUT_S = 1.0
QUERY_TIMEOUT_S = 3.0


class StagePublic(StageInfo):
    """A stage's info (services/bus/messages.py) plus what the console needs to show it."""

    online: bool
    busy: bool = Field(description="Running an operation, or leased to an owner.")
    state: str = Field(description="The stage's own state (idle, running, faulted, …).")
    owner: str | None = Field(None, description="Who holds the stage's lease, if anyone.")
    running_run: str | None = Field(None, description="The run of this backend running on the stage.")
    queue: list[str] = Field(default_factory=list, description="Runs of this backend waiting for the stage, in order.")
    position: dict[str, float] = Field(default_factory=dict, description="Measured position per axis (µm), while idle.")
    last_applied: dict[str, float] = Field(default_factory=dict, description="The last command applied per axis (V).")


class StagesPublic(BaseModel):
    data: list[StagePublic]
    count: int


def stage_public(session: zenoh.Session, stage_id: str, runs: RunManager) -> StagePublic | None:
    """The stage's info and state, or None when it does not answer."""
    client = StageClient(session, stage_id, timeout_s=QUERY_TIMEOUT_S)
    try:
        info, status = client.info(), client.status()
    except RemoteError:
        return None
    busy = status.state == "running" or status.owner is not None
    return StagePublic(**info.model_dump(), online=True, busy=busy, state=status.state, owner=status.owner,
                       running_run=runs.running_on(stage_id), queue=runs.queued_on(stage_id),
                       position=status.position, last_applied=status.last_applied)


@router.get("", response_model=StagesPublic)
def read_stages(session: SessionDep, runs: RunsDep, settings: SettingsDep) -> StagesPublic:
    """The stages on the bus; the stack's own stage (setting ``stage_id``) first, the console's default."""
    ids = sorted(list_stages(session, timeout_s=LIST_TIMEOUT_S), key=lambda stage_id: (stage_id != settings.stage_id, stage_id))
    found = [stage_public(session, stage_id, runs) for stage_id in ids]
    data = [stage for stage in found if stage is not None]
    return StagesPublic(data=data, count=len(data))


@router.get("/{stage_id}", response_model=StagePublic)
def read_stage(stage_id: str, session: SessionDep, runs: RunsDep) -> StagePublic:
    try:
        check_id(stage_id)
    except ValueError:
        raise NotFound(f"no stage {stage_id!r} on the bus") from None
    if stage_id not in list_stages(session, timeout_s=LIST_TIMEOUT_S):
        raise NotFound(f"no stage {stage_id!r} on the bus")
    stage = stage_public(session, stage_id, runs)
    if stage is None:
        raise NotFound(f"stage {stage_id!r} did not answer")
    return stage
