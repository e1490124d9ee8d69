"""The FastAPI application: ``create_app(settings)``."""

from __future__ import annotations

from collections.abc import AsyncIterator
from contextlib import asynccontextmanager

from fastapi import FastAPI

from backend import __version__
from backend.errors import ERROR_RESPONSES, install_error_handlers
from backend.routes import datasets, health, models, signals, stages
from backend.routes import console
from services.bus.config import open_session
from services.settings import Settings


def create_app(settings: Settings) -> FastAPI:
    """The backend for ``settings``; its lifespan holds one Zenoh session (a normal peer of the bus)."""

    @asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        app.state.session = open_session(settings)
        try:
            yield
        finally:
            app.state.session.close()

    app = FastAPI(title="piezolab", version=__version__, lifespan=lifespan, responses=ERROR_RESPONSES,
                  openapi_url="/api/openapi.json", docs_url="/api/docs", redoc_url=None)
    app.state.settings = settings
    install_error_handlers(app)
    for module in (health, stages, signals, datasets, models):
        app.include_router(module.router, prefix="/api")
    console.mount(app)  # the browser console at / (after the API routes, which it must not shadow)
    return app
