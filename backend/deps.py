"""Typed dependencies: the settings, the one Zenoh session and the run manager, all held by the app."""

from __future__ import annotations

from typing import Annotated

import zenoh
from fastapi import Depends, Request

from backend.config import BackendSettings
from backend.runs.manager import RunManager


def get_settings(request: Request) -> BackendSettings:
    return request.app.state.settings


def get_session(request: Request) -> zenoh.Session:
    return request.app.state.session


SettingsDep = Annotated[BackendSettings, Depends(get_settings)]
SessionDep = Annotated[zenoh.Session, Depends(get_session)]


def get_runs(request: Request) -> RunManager:
    return request.app.state.runs


RunsDep = Annotated[RunManager, Depends(get_runs)]
