"""``piezolab control``: serve the control service until interrupted."""

from __future__ import annotations

import logging
import signal
import threading

from services.bus.config import open_session
from services.control.service import ControlService
from services.settings import Settings


def serve_control(settings: Settings) -> int:
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(levelname)s %(message)s")
    session = open_session(settings)
    service = ControlService(session, settings.control_id, settings.data_dir, ident_id=settings.ident_id)
    stop = threading.Event()
    signal.signal(signal.SIGINT, lambda *_: stop.set())
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    print(f"control {settings.control_id} ready", flush=True)
    stop.wait()
    service.close()
    session.close()
    return 0
