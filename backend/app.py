"""The FastAPI application: ``create_app(settings)``.

The lifespan holds what every request shares: one Zenoh session (a normal peer of the
bus), the run store (SQLite under the data directory), the run manager with its
per-stage queues, and the viser panels (their own port) that share the manager.
"""

from __future__ import annotations

import threading
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager
from pathlib import Path

from fastapi import FastAPI

from backend import __version__
from backend.auth import install_auth
from backend.config import BackendSettings
from backend.errors import ERROR_RESPONSES, install_error_handlers
from backend.limits import BodyLimit
from backend.memory import trim_after_runs
from backend.routes import batches, console, datasets, halt, health, models, registry, runs, signals, stages
from backend.panels.viser_app import start_panels
from backend.runs.manager import RunManager
from backend.runs.recovery import complete_interrupted_logs, stop_orphaned_jobs
from backend.runs.store import RunStore
from piezolab import decimation
from services.bus.config import open_session

STORE_FILE = "piezolab.sqlite3"


def create_app(settings: BackendSettings) -> FastAPI:
    """The backend for ``settings``."""

    @asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        app.state.session = open_session(settings, role="backend")
        app.state.store = RunStore(Path(settings.data_dir) / STORE_FILE)
        app.state.runs = RunManager(app.state.session, settings, app.state.store)
        app.state.runs.subscribe(trim_after_runs)  # a run's record leaves the arenas when it ends
        stop_orphaned_jobs(app.state.session, settings, app.state.store)  # before any new run can be queued
        complete_interrupted_logs(app.state.session, settings, app.state.store)
        panels = start_panels(settings, app.state.runs)
        panels.signal_panel.add_stages(extra.stage_id for extra in settings.extra_stage_settings())
        app.state.panels_url = panels.url
        print(f"viser panels at {panels.url}", flush=True)
        # The XY plots' decimation kernel, loaded off the event loop before a run page asks for it.
        threading.Thread(target=decimation.warm_up, name="warm-decimation", daemon=True).start()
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
    # Middleware added later wraps what was added before: the guard runs first, then the
    # catch-all for unexpected errors, then the body limits, nearest the routes.
    app.add_middleware(BodyLimit, settings=settings)
    install_error_handlers(app)
    install_auth(app, settings)
    for module in (health, stages, halt, signals, datasets, models, runs, batches, registry):
        app.include_router(module.router, prefix="/api")
    console.mount(app)  # the browser console at / (after the API routes, which it must not shadow)
    return app

