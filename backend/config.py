"""What the backend reads of the stack's settings (``BackendSettings``), and of its environment.

The settings are the stack's (stack/settings.py), above this package: the backend names only
what it reads, the services' part (services/config.py) and its own.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Literal, Protocol, runtime_checkable

from services.config import ServiceSettings

ApiAuth = Literal["auto", "token"]

# Tells the backend its output is relayed to a terminal (backend/auth.py shows a new API token only
# there: never into a log). Not a setting: the launcher (stack/launch.py) sets it for a child whose
# output it relays, and drops it from what a child inherits otherwise.
RELAYED_TO_TERMINAL_ENV = "PIEZOLAB_RELAYED_TO_TERMINAL"


@runtime_checkable
class BackendSettings(ServiceSettings, Protocol):
    """The settings the backend reads besides the services' ones: its ports and the API's guard, the
    ids of the services it drives, the limits it checks before a run is queued."""

    http_port: int
    viser_port: int
    api_token: str | None
    api_auth: ApiAuth
    allowed_hosts: list[str]
    max_upload_bytes: int
    max_samples: int
    stage_id: str
    ident_id: str
    control_id: str

    @property
    def zenoh_endpoint(self) -> str:
        """The well-known endpoint of this stack's bus."""
        ...

    def extra_stage_settings(self) -> Sequence[BackendSettings]:
        """The settings of each extra stage's process (the backend reads their stage ids)."""
        ...
