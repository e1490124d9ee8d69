"""``piezolab control``: serve the control service until interrupted."""

from __future__ import annotations

from services.control.service import ControlService, compile_remote_stepper
from services.serve import serve_until_stopped
from services.settings import Settings
from services.standby import wait_for_takeover


def serve_control(settings: Settings, *, spare: bool = False) -> int:
    """Serve the control service; a ``spare`` loads its kernels first, then waits to take over."""
    if spare:
        compile_remote_stepper()
        if not wait_for_takeover(f"control {settings.control_id}"):
            return 0
    return serve_until_stopped(
        settings, lambda session: ControlService(session, settings.control_id, settings.data_dir,
                                                 ident_id=settings.ident_id),
        f"control {settings.control_id} ready", role="control")
