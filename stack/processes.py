"""The stack's processes: ``piezolab stage|ident|control|backend`` each serve one until interrupted.

Each function imports what its own process needs when it is called, so that a stage process
loads no web framework and a backend no stage driver.
"""

from __future__ import annotations

import logging
import os
import sys

from stack.serve import serve_until_stopped
from stack.settings import Settings
from stack.standby import wait_for_takeover


GRACEFUL_SHUTDOWN_S = 5.0


def _one_blas_thread() -> None:
    """BLAS in one thread, for the processes whose linear algebra is small: the stage and control.

    Their matrices are a model's few states, so BLAS's worker threads (one per core) buy
    nothing, and they cost where it counts: a peer notices a killed process only when its
    sockets close, once every thread has exited. With three busy processes on two cores, a
    process that had imported the control service took 28-141 ms to exit after SIGKILL with
    those threads and 28-55 ms without (4 kills each, issue 12); a stage must be safe within
    100 ms of its controller's death. Effective
    only before numpy is first imported, which the commands here do after this call; a
    value set in the environment is kept.
    """
    if "numpy" in sys.modules:
        logging.getLogger("piezolab").warning("numpy was imported before its BLAS threads could be limited")
    for variable in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ.setdefault(variable, "1")


def serve_stage(settings: Settings, *, spare: bool = False) -> int:
    """Serve the stage; a ``spare`` builds its driver and compiles its loops first, then waits to take over."""
    _one_blas_thread()
    from services.stage.driver import SimulatedStageDriver
    from services.stage.executor import prepare_executor
    from services.stage.service import StageService

    driver = SimulatedStageDriver(settings.plant, seed=settings.seed)  # compiles the plant before "ready"
    if spare:
        prepare_executor(driver)
        if not wait_for_takeover(f"stage {settings.stage_id}"):
            return 0
    logging.getLogger("piezolab.stage").info("stage %s (simulated %s) on Zenoh %s %s", settings.stage_id,
                                             settings.plant, settings.zenoh_mode, settings.zenoh_endpoint)
    return serve_until_stopped(
        settings, lambda session: StageService(session, settings.stage_id, driver, watchdog_ms=settings.watchdog_ms,
                                               max_samples=settings.max_samples),
        f"stage {settings.stage_id} ready", role="stage")


def serve_ident(settings: Settings, service_id: str, *, spare: bool = False) -> int:
    """Serve the identification service; a ``spare`` (its modules imported) waits to take over first."""
    from services.ident.service import IdentService

    if spare and not wait_for_takeover(f"ident {service_id}"):
        return 0
    return serve_until_stopped(settings, lambda session: IdentService(session, service_id, settings.data_dir),
                               f"ident {service_id} ready", role="ident")


def serve_control(settings: Settings, *, spare: bool = False) -> int:
    """Serve the control service; a ``spare`` loads its kernels first, then waits to take over."""
    _one_blas_thread()
    from services.control.service import ControlService, compile_remote_stepper

    if spare:
        compile_remote_stepper()
        if not wait_for_takeover(f"control {settings.control_id}"):
            return 0
    return serve_until_stopped(
        settings, lambda session: ControlService(session, settings.control_id, settings.data_dir,
                                                 ident_id=settings.ident_id),
        f"control {settings.control_id} ready", role="control")


def serve_backend(settings: Settings, *, spare: bool = False) -> int:
    """Serve the API with uvicorn on ``settings.bind:settings.http_port``; a ``spare`` builds the app first
    (no port, no bus, no store open), then waits to take over."""
    import uvicorn

    from backend.app import create_app
    from backend.memory import limit_malloc_arenas
    from piezolab import decimation

    class _Server(uvicorn.Server):
        """Says "backend ready at …" once the socket listens (and the lifespan has opened the bus)."""

        async def startup(self, sockets=None) -> None:
            await super().startup(sockets=sockets)
            if self.should_exit or not self.servers:
                return
            host, port = self.servers[0].sockets[0].getsockname()[:2]
            print(f"backend ready at http://{host}:{port}/api/", flush=True)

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
