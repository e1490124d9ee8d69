"""``piezolab control``: serve the control service until interrupted."""

from __future__ import annotations

from services.control.service import ControlService
from services.serve import serve_until_stopped
from services.settings import Settings


def serve_control(settings: Settings) -> int:
    return serve_until_stopped(
        settings, lambda session: ControlService(session, settings.control_id, settings.data_dir,
                                                 ident_id=settings.ident_id),
        f"control {settings.control_id} ready", role="control")
