"""``piezolab stage``: serve one stage until interrupted."""

from __future__ import annotations

import logging

from services.serve import serve_until_stopped
from services.settings import Settings
from services.stage.driver import SimulatedStageDriver
from services.stage.service import StageService


def serve_stage(settings: Settings) -> int:
    driver = SimulatedStageDriver(settings.plant, seed=settings.seed)  # compiles the plant before "ready"
    logging.getLogger("piezolab.stage").info("stage %s (simulated %s) on Zenoh %s %s", settings.stage_id,
                                             settings.plant, settings.zenoh_mode, settings.zenoh_endpoint)
    return serve_until_stopped(
        settings, lambda session: StageService(session, settings.stage_id, driver, watchdog_ms=settings.watchdog_ms,
                                               max_samples=settings.max_samples),
        f"stage {settings.stage_id} ready", role="stage")
