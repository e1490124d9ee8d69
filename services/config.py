"""What the services read of the stack's settings: ``ServiceSettings``.

The settings themselves (their defaults, validation, flags and ``PIEZOLAB_*`` variables) are
the stack's (stack/settings.py), above this package; code here names only what it reads, so
that any value with these attributes configures it (the stack's ``Settings`` is one).
"""

from __future__ import annotations

from pathlib import Path
from typing import Literal, Protocol, runtime_checkable

ZenohMode = Literal["peer", "client", "router"]
BusAuth = Literal["auto", "usrpwd", "off"]


@runtime_checkable
class ServiceSettings(Protocol):
    """The settings services/ reads: where its files live and how to join the stack's bus
    (services/bus/config.py, auth.py, certs.py)."""

    data_dir: Path
    bind: str
    zenoh_port: int
    zenoh_mode: ZenohMode
    zenoh_connect: list[str]
    zenoh_config: Path | None
    bus_auth: BusAuth
    bus_secret: str | None
    bus_tls_ca: Path | None
    bus_tls_cert: Path | None
    bus_tls_key: Path | None

    @property
    def bus_role_certificates(self) -> bool:
        """True when the bus's links are mutual TLS with the stack's own role certificates."""
        ...

    @property
    def bus_scheme(self) -> str:
        """``tls`` when the bus's links are TLS ones, else ``tcp``."""
        ...
