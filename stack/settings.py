"""Settings of every piezolab process, from one place.

Precedence: command-line flag > ``PIEZOLAB_*`` environment variable > default.
Every field below is a real setting: ``docker-compose.yml`` may only use these
variable names (a test checks it).
"""

from __future__ import annotations

import re
from pathlib import Path
from typing import Annotated

from pydantic import Field, field_validator, model_validator
from pydantic_settings import BaseSettings, NoDecode, SettingsConfigDict

from backend.config import ApiAuth
from services.config import BusAuth, ZenohMode


class Settings(BaseSettings):
    """Settings shared by the stage, ident and control services and the backend."""

    model_config = SettingsConfigDict(env_prefix="PIEZOLAB_", extra="forbid")

    data_dir: Path = Field(Path("var"), description="Where SQLite, MCAP logs and reports live.")
    bind: str = Field("127.0.0.1", description="Address the HTTP server, viser and Zenoh listen on.")
    http_port: int = Field(8600, ge=0, le=65535, description="Backend HTTP port.")
    viser_port: int = Field(8601, ge=0, le=65535, description="viser panel port.")
    zenoh_port: int = Field(7447, ge=0, le=65535, description="Well-known Zenoh port of this stack.")
    zenoh_mode: ZenohMode = Field("peer", description="peer (embedded default), client (to a router) or router.")
    zenoh_connect: Annotated[list[str], NoDecode] = Field(
        default_factory=list,
        description="Extra Zenoh endpoints to connect to, e.g. tcp/router-host:7447 (client mode).",
    )
    zenoh_config: Path | None = Field(
        None, description="JSON5 Zenoh config file merged over the defaults (TLS, access control)."
    )
    stage_id: str = Field("xt1", pattern=r"^[A-Za-z0-9_-]+$", description="Id of the stage a stage service serves.")
    ident_id: str = Field("ident1", pattern=r"^[A-Za-z0-9_-]+$", description="Id of an identification service.")
    control_id: str = Field("control1", pattern=r"^[A-Za-z0-9_-]+$", description="Id of a control service.")
    plant: str = Field("xt-stage", description="Simulated plant a stage service runs (PLANT.md).")
    extra_stages: Annotated[list[str], NoDecode] = Field(
        default_factory=lambda: ["cc1:cc-actuator"],
        description="More simulated stages `piezolab up` starts, as id:plant (comma-separated; empty for none). "
                    "The default cc1 runs Chen & Chen's actuator for the compound-control experiment.")
    seed: int = Field(0, description="Seed of the simulated plant's noise.")
    watchdog_ms: float = Field(50.0, gt=0, description="Closed-loop watchdog: safe state after this long without a command.")
    max_samples: int = Field(10_000_000, gt=0, description="Longest waveform accepted, in samples.")
    api_token: str | None = Field(None, min_length=16, description="Bearer token of mutating REST requests when the "
                                  "backend listens beyond loopback (generated into <data_dir>/api-token if unset).")
    api_auth: ApiAuth = Field("auto", description="auto: a bearer token beyond loopback only; "
                                               "token: on loopback too (e.g. behind a local reverse proxy).")
    allowed_hosts: Annotated[list[str], NoDecode] = Field(
        default_factory=list,
        description="Host names the backend answers to besides loopback and its bind address (comma-separated), "
                    "e.g. the lab machine's name when it binds 0.0.0.0; any other Host header is refused "
                    "(DNS rebinding, backend/security.py).")
    bus_auth: BusAuth = Field(
        "auto", description="auto: only sessions with the stack's bus credentials join its Zenoh bus "
                            "(services/bus/auth.py), and in peer mode every link is mutual TLS with a "
                            "certificate per role (services/bus/certs.py) so that every process applies the "
                            "roles' access rules (services/bus/access.py); usrpwd: the credentials only; "
                            "off: anyone who reaches the port joins.")
    bus_secret: str | None = Field(None, min_length=16, pattern=r"^[A-Za-z0-9_.~-]+$",
                                   description="The bus password (the same on every host of a stack); generated "
                                               "into <data_dir>/bus-secret if unset.")
    bus_tls_ca: Path | None = Field(
        None, description="CA certificate of the bus's TLS links: when set, the stack's Zenoh endpoints are tls/ "
                          "ones and a client accepts only a router whose certificate this CA signed "
                          "(several hosts; docs/architecture.md).")
    bus_tls_cert: Path | None = Field(None, description="Certificate a router (or listening peer) presents on TLS links.")
    bus_tls_key: Path | None = Field(None, description="Private key of bus_tls_cert (keep it mode 0600).")
    standby: bool = Field(True, description="piezolab up keeps a spare of each service started and prepared, "
                          "which takes over at once when the service dies (stack/standby.py).")
    max_upload_bytes: int = Field(64 << 20, gt=0, le=512 << 20, description="Largest dataset file accepted, bytes.")

    @field_validator("zenoh_connect", "extra_stages", "allowed_hosts", mode="before")
    @classmethod
    def _split_endpoints(cls, value: object) -> object:
        # Environment variables carry lists as "a,b"; pydantic-settings would want JSON.
        if isinstance(value, str):
            return [item.strip() for item in value.split(",") if item.strip()]
        return value

    @field_validator("extra_stages")
    @classmethod
    def _check_extra_stages(cls, value: list[str]) -> list[str]:
        for item in value:
            stage_id, _, plant = item.partition(":")
            if not plant or not re.fullmatch(r"[A-Za-z0-9_-]+", stage_id):
                raise ValueError(f"extra_stages: {item!r} is not id:plant (e.g. cc1:cc-actuator)")
        return value

    @model_validator(mode="after")
    def _check_tls(self) -> "Settings":
        if (self.bus_tls_cert is None) != (self.bus_tls_key is None):
            raise ValueError("bus_tls_cert and bus_tls_key go together (a certificate and its private key)")
        if self.zenoh_mode == "router" and self.bus_tls_ca and not self.bus_tls_cert:
            raise ValueError("bus_tls_ca on a router needs bus_tls_cert and bus_tls_key: it presents them to its clients")
        return self

    @property
    def bus_role_certificates(self) -> bool:
        """True when the bus's links are mutual TLS with the stack's own role certificates: a peer-mode
        bus with ``bus_auth = "auto"`` and no TLS files given (services/bus/certs.py)."""
        return (self.zenoh_mode == "peer" and self.bus_auth == "auto"
                and self.bus_tls_ca is None and self.bus_tls_cert is None)

    @property
    def bus_scheme(self) -> str:
        """``tls`` when the bus's links are TLS ones, else ``tcp``."""
        return "tls" if self.bus_tls_ca or self.bus_tls_cert or self.bus_role_certificates else "tcp"

    def extra_stage_settings(self) -> list["Settings"]:
        """The settings of each extra stage's process (its id and plant; the rest shared)."""
        out = []
        for item in self.extra_stages:
            stage_id, _, plant = item.partition(":")
            out.append(self.model_copy(update={"stage_id": stage_id, "plant": plant}))
        return out

    @property
    def zenoh_endpoint(self) -> str:
        """The well-known endpoint of this stack's bus."""
        host = "127.0.0.1" if self.bind in ("0.0.0.0", "::") else self.bind
        return f"{self.bus_scheme}/{host}:{self.zenoh_port}"


def load_settings(**overrides: object) -> Settings:
    """Settings from the environment, with explicit overrides (flags) on top; ``None`` means "not given"."""
    return Settings(**{key: value for key, value in overrides.items() if value is not None})
