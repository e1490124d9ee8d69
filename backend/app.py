"""The FastAPI application: ``create_app(settings)``.

The lifespan holds what every request shares: one Zenoh session (a normal peer of the
bus), the run store (SQLite under the data directory), the run manager with its
per-stage queues, and the viser panels (their own port) that share the manager.
"""

from __future__ import annotations

from collections.abc import AsyncIterator
from contextlib import asynccontextmanager
from pathlib import Path

from fastapi import FastAPI

from backend import __version__
from backend.auth import install_auth
from backend.errors import ERROR_RESPONSES, install_error_handlers
from backend.routes import batches, console, datasets, halt, health, models, runs, signals, stages
from backend.panels.viser_app import start_panels
from backend.runs.manager import RunManager
from backend.runs.recovery import complete_interrupted_logs
from backend.runs.store import RunStore
from services.bus.config import open_session
from services.settings import Settings

STORE_FILE = "piezolab.sqlite3"


def create_app(settings: Settings) -> FastAPI:
    """The backend for ``settings``."""

    @asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        app.state.session = open_session(settings)
        app.state.store = RunStore(Path(settings.data_dir) / STORE_FILE)
        app.state.runs = RunManager(app.state.session, settings, app.state.store)
        complete_interrupted_logs(app.state.session, settings, app.state.store)
        panels = start_panels(settings, app.state.runs)
        panels.signal_panel.add_stages(extra.stage_id for extra in settings.extra_stage_settings())
        app.state.panels_url = panels.url
        print(f"viser panels at {panels.url}", flush=True)
        try:
            yield
        finally:
            panels.close()
            app.state.runs.close()
            app.state.store.close()
            app.state.session.close()

    app = FastAPI(title="piezolab", version=__version__, lifespan=lifespan, responses=ERROR_RESPONSES,
                  openapi_url="/api/openapi.json", docs_url="/api/docs", redoc_url=None)
    app.state.settings = settings
    app.state.panels_url = None
    install_error_handlers(app)
    install_auth(app, settings)
    for module in (health, stages, halt, signals, datasets, models, runs, batches):
        app.include_router(module.router, prefix="/api")
    _add_run_spec_schemas(app)
    console.mount(app)  # the browser console at / (after the API routes, which it must not shadow)
    return app


def _add_run_spec_schemas(app: FastAPI) -> None:
    """OpenAPI: the run specs' models (the runs route parses its body itself, see routes/runs.py)."""
    build = app.openapi

    def openapi() -> dict:
        if app.openapi_schema is None:
            schema = build()
            schema.setdefault("components", {}).setdefault("schemas", {}).update(runs.RUN_SPEC_SCHEMAS)
            app.openapi_schema = schema
        return app.openapi_schema

    app.openapi = openapi
