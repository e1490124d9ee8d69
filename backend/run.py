"""``piezolab backend``: serve the API with uvicorn on ``settings.bind:settings.http_port``."""

from __future__ import annotations

import uvicorn

from backend.app import create_app
from backend.memory import limit_malloc_arenas
from piezolab import decimation
from services.settings import Settings
from services.standby import wait_for_takeover


GRACEFUL_SHUTDOWN_S = 5.0


class _Server(uvicorn.Server):
    """Says "backend ready at …" once the socket listens (and the lifespan has opened the bus)."""

    async def startup(self, sockets=None) -> None:
        await super().startup(sockets=sockets)
        if self.should_exit or not self.servers:
            return
        host, port = self.servers[0].sockets[0].getsockname()[:2]
        print(f"backend ready at http://{host}:{port}/api/", flush=True)


def serve_backend(settings: Settings, *, spare: bool = False) -> int:
    """Serve the API; a ``spare`` builds the app first (no port, no bus, no store open), then waits to take over."""
    limit_malloc_arenas()  # before uvicorn and Zenoh start their threads (backend/memory.py)
    app = create_app(settings)  # the lifespan (bus session, run store, recovery) runs once uvicorn starts
    if spare:
        # What the lifespan would load in the background (~1 s holding the GIL) is loaded while
        # standing by: a backend that takes over answers its first requests at once.
        decimation.warm_up()
        if not wait_for_takeover("backend"):
            return 0
    # A bounded graceful stop: requests still open after it are cut, so SIGTERM always ends the process.
    config = uvicorn.Config(app, host=settings.bind, port=settings.http_port,
                            log_level="info", lifespan="on", timeout_graceful_shutdown=GRACEFUL_SHUTDOWN_S)
    _Server(config).run()
    return 0
