"""``piezolab ident``: serve the identification service until interrupted."""

from __future__ import annotations

from services.ident.service import IdentService
from services.serve import serve_until_stopped
from services.settings import Settings
from services.standby import wait_for_takeover


def serve_ident(settings: Settings, service_id: str, *, spare: bool = False) -> int:
    """Serve the identification service; a ``spare`` (its modules imported) waits to take over first."""
    if spare and not wait_for_takeover(f"ident {service_id}"):
        return 0
    return serve_until_stopped(settings, lambda session: IdentService(session, service_id, settings.data_dir),
                               f"ident {service_id} ready", role="ident")
