"""``piezolab ident``: serve the identification service until interrupted."""

from __future__ import annotations

from services.ident.service import IdentService
from services.serve import serve_until_stopped
from services.settings import Settings


def serve_ident(settings: Settings, service_id: str) -> int:
    return serve_until_stopped(settings, lambda session: IdentService(session, service_id, settings.data_dir),
                               f"ident {service_id} ready", role="ident")
