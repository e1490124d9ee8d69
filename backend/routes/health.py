"""``GET /api/health``: the backend is up, and which bus it is on."""

from __future__ import annotations

from typing import Literal

from fastapi import APIRouter, Request
from pydantic import BaseModel, Field

from backend import __version__
from backend.auth import auth_required
from backend.deps import SettingsDep
from services.config import ZenohMode

router = APIRouter(tags=["health"])


class BusPublic(BaseModel):
    mode: ZenohMode
    endpoint: str


class HealthPublic(BaseModel):
    status: Literal["ok"] = "ok"
    version: str
    bus: BusPublic
    panels_url: str | None = Field(None, description="The viser panels of this backend, when they run.")
    auth: bool = Field(description="Mutating requests need a bearer token (the backend listens beyond loopback).")


@router.get("/health", response_model=HealthPublic)
def read_health(request: Request, settings: SettingsDep) -> HealthPublic:
    return HealthPublic(version=__version__, bus=BusPublic(mode=settings.zenoh_mode, endpoint=settings.zenoh_endpoint),
                        panels_url=request.app.state.panels_url, auth=auth_required(settings))
