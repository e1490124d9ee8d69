"""``piezolab stage``: serve one stage until interrupted."""

from __future__ import annotations

import logging

from services.serve import serve_until_stopped
from services.stage.executor import prepare_executor
from services.standby import wait_for_takeover
from services.settings import Settings
from services.stage.driver import SimulatedStageDriver
from services.stage.service import StageService


def serve_stage(settings: Settings, *, spare: bool = False) -> int:
    """Serve the stage; a ``spare`` builds its driver and compiles its loops first, then waits to take over."""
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
