"""``GET /api/registry``: the identification methods, hysteresis families and controller types the
backend knows, with what each controller needs (backend/registry.py), for forms to offer."""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter
from pydantic import BaseModel, Field

from backend.registry import registry

router = APIRouter(tags=["registry"])


class MethodEntry(BaseModel):
    name: str
    default: bool = Field(description="Played by an identification run that names no methods.")
    description: str = ""
    needs: list[str] = Field(default_factory=list, description="The records it needs (degenerate, sweep, …).")


class ControllerEntry(BaseModel):
    models: list[str] = Field(description="Methods whose models its 'model' may name (empty: it takes none).")
    model_required: bool
    defaults: dict[str, Any] = Field(description="The parameters a form starts from.")
    description: str = ""


class RegistryPublic(BaseModel):
    methods: list[MethodEntry]
    families: list[str] = Field(description="Hysteresis families of the sandwich procedure, 'auto' first.")
    controllers: dict[str, ControllerEntry]


@router.get("/registry", response_model=RegistryPublic)
def read_registry() -> dict[str, Any]:
    return registry()
