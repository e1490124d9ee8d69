"""Run one bus service until SIGINT/SIGTERM: the common body of ``piezolab stage|ident|control``."""

from __future__ import annotations

import gc
import logging
import signal
import threading
from typing import Any, Callable

import zenoh

from services.bus.config import open_session
from services.presence import AlreadyOnTheBus
from stack.settings import Settings


def serve_until_stopped(settings: Settings, make_service: Callable[[zenoh.Session], Any], ready_line: str, *,
                        role: str) -> int:
    """Open the session of ``role`` (its bus credentials, services/bus/auth.py), build the service,
    print ``ready_line`` (what launchers wait for), block, close."""
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(levelname)s %(message)s")
    session = open_session(settings, role=role)
    try:
        service = make_service(session)
    except AlreadyOnTheBus as error:
        print(f"piezolab: {error}", flush=True)
        session.close()
        return 2
    stop = threading.Event()
    signal.signal(signal.SIGINT, lambda *_: stop.set())
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    # What start-up built (modules, compiled kernels, the service: ~160,000 tracked objects in
    # a stage) goes to the permanent generation: a full collection then scans only what came
    # after. Unfrozen, one took ~50 ms in the stage process, the default watchdog of a remote
    # loop, and a collection holds the GIL: the loop's steps and the watchdog's check wait.
    gc.freeze()
    print(ready_line, flush=True)
    stop.wait()
    service.close()
    session.close()
    return 0
