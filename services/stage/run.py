"""``piezolab stage``: serve one stage until interrupted."""

from __future__ import annotations

import logging
import signal
import threading

from services.bus.config import open_session
from services.settings import Settings
from services.stage.driver import SimulatedStageDriver
from services.stage.service import StageService


def serve_stage(settings: Settings) -> int:
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(levelname)s %(message)s")
    driver = SimulatedStageDriver(settings.plant, seed=settings.seed)
    session = open_session(settings)
    service = StageService(session, settings.stage_id, driver, watchdog_ms=settings.watchdog_ms,
                           max_samples=settings.max_samples)
    stop = threading.Event()
    signal.signal(signal.SIGINT, lambda *_: stop.set())
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    logging.getLogger("piezolab.stage").info(
        "stage %s (simulated %s) on Zenoh %s %s", settings.stage_id, settings.plant, settings.zenoh_mode, settings.zenoh_endpoint)
    print(f"stage {settings.stage_id} ready", flush=True)
    stop.wait()
    service.close()
    session.close()
    return 0
