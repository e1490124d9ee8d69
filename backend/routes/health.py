"""``GET /api/health``: the backend is up, and which bus it is on."""

from __future__ import annotations

from typing import Literal

from fastapi import APIRouter
from pydantic import BaseModel

from backend import __version__
from backend.deps import SettingsDep
from services.settings import ZenohMode

router = APIRouter(tags=["health"])


class BusPublic(BaseModel):
    mode: ZenohMode
    endpoint: str


class HealthPublic(BaseModel):
    status: Literal["ok"] = "ok"
    version: str
    bus: BusPublic


@router.get("/health", response_model=HealthPublic)
def read_health(settings: SettingsDep) -> HealthPublic:
    return HealthPublic(version=__version__, bus=BusPublic(mode=settings.zenoh_mode, endpoint=settings.zenoh_endpoint))
