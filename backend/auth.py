"""The API token, and installing the request guard and CORS.

The token is the ``api_token`` setting, or one generated on first start into
``<data_dir>/api-token`` (mode 0600) and shown once, on a terminal only (where the output
is a log, only the file is named). On 127.0.0.1 (the embedded default)
a mutating request needs the token, the console's own origin, or no Origin at all (a
script, not a browser; backend/security.py).
Bound to any other address, every POST, PUT, PATCH and DELETE needs
``Authorization: Bearer <token>``. Reads stay open, so a dashboard on the lab network can
watch without the token. ``api_auth = "token"`` asks for the token on loopback too (a
backend behind a local reverse proxy).
"""

from __future__ import annotations

import ipaddress
import os
import secrets
import sys
from pathlib import Path

from fastapi import FastAPI
from fastapi.middleware.cors import CORSMiddleware

from backend.config import RELAYED_TO_TERMINAL_ENV, BackendSettings
from backend.security import RequestGuard, allowed_hosts

TOKEN_FILE = "api-token"


def is_loopback(host: str) -> bool:
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def api_token(settings: BackendSettings) -> tuple[str, bool]:
    """The token, and whether it was generated just now (so the caller prints it once)."""
    if settings.api_token:
        return settings.api_token, False
    path = Path(settings.data_dir) / TOKEN_FILE
    if path.exists():
        return path.read_text().strip(), False
    path.parent.mkdir(parents=True, exist_ok=True)
    token = secrets.token_urlsafe(32)
    descriptor = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    with os.fdopen(descriptor, "w") as file:
        file.write(token + "\n")
    return token, True


def install_auth(app: FastAPI, settings: BackendSettings) -> str:
    """Add the request guard (Host, Origin, content type, bearer token: backend/security.py) and CORS
    for the console's own origin; returns the token.

    The token always exists (a script on loopback may present it); it is required beyond
    loopback or with ``api_auth = "token"``. A freshly generated one is shown once, on the
    terminal only (``show_generated_token``), never through logging.
    """
    own_origins = [f"http://{host}:{settings.http_port}" for host in allowed_hosts(settings) if ":" not in host]
    app.add_middleware(CORSMiddleware, allow_origins=own_origins, allow_methods=["*"],
                       allow_headers=["Authorization", "Content-Type"])
    token, generated = api_token(settings)
    if generated:
        show_generated_token(token, Path(settings.data_dir) / TOKEN_FILE)
    # Added last, so it runs first: a refused request reaches neither CORS nor a route.
    app.add_middleware(RequestGuard, hosts=allowed_hosts(settings), token=token,
                       token_required=auth_required(settings))
    return token


def on_terminal() -> bool:
    """Whether what this process writes to stderr reaches a terminal and no log: stderr is one, or the
    process that started it relays its output to one (``piezolab up`` in a terminal: stack/launch.py)."""
    try:
        return sys.stderr.isatty() or os.environ.get(RELAYED_TO_TERMINAL_ENV) == "1"
    except (AttributeError, ValueError):  # no stderr, or a closed one
        return False


def show_generated_token(token: str, path: Path) -> None:
    """Show a token generated just now, once: on a terminal the token itself; where the output may
    be kept (systemd's journal, ``docker compose logs``, ``piezolab up > file``) only where it is,
    so the token lives in the 0600 file alone. A later start reads the file and shows nothing."""
    if on_terminal():
        print(f"backend: generated API token (kept in {path}): {token}", file=sys.stderr, flush=True)
    else:
        print(f"backend: generated an API token into {path} (mode 0600); not shown here, as this output "
              f"is not a terminal and may be a log: read it from that file", file=sys.stderr, flush=True)


def auth_required(settings: BackendSettings) -> bool:
    return settings.api_auth == "token" or not is_loopback(settings.bind)
