"""Bearer-token auth for mutating requests when the backend listens beyond loopback; CORS.

On 127.0.0.1 (the embedded default) only this machine can reach the API and no token is
asked. Bound to any other address, every POST, PUT, PATCH and DELETE needs
``Authorization: Bearer <token>``: the ``api_token`` setting, or one generated on first
start into ``<data_dir>/api-token`` (mode 0600) and printed once. Reads stay open, so a
dashboard on the lab network can watch without the token. ``api_auth = "token"`` asks for
the token on loopback too (a backend behind a local reverse proxy).
"""

from __future__ import annotations

import ipaddress
import os
import secrets
from pathlib import Path

from fastapi import FastAPI, Request
from fastapi.middleware.cors import CORSMiddleware
from fastapi.responses import JSONResponse

from services.settings import Settings

MUTATING = {"POST", "PUT", "PATCH", "DELETE"}
TOKEN_FILE = "api-token"


def is_loopback(host: str) -> bool:
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def api_token(settings: Settings) -> tuple[str, bool]:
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


def install_auth(app: FastAPI, settings: Settings) -> str | None:
    """Add the token check (beyond loopback) and CORS for the console's own origin; returns the token or None."""
    own_origins = [f"http://{host}:{settings.http_port}" for host in {settings.bind, "127.0.0.1", "localhost"}]
    app.add_middleware(CORSMiddleware, allow_origins=own_origins, allow_methods=["*"],
                       allow_headers=["Authorization", "Content-Type"])
    if settings.api_auth == "auto" and is_loopback(settings.bind):
        return None
    token, generated = api_token(settings)
    if generated:
        print(f"backend: generated API token (kept in {Path(settings.data_dir) / TOKEN_FILE}): {token}", flush=True)
    expected = f"Bearer {token}"

    @app.middleware("http")
    async def require_token(request: Request, call_next):
        if request.method in MUTATING and request.url.path.startswith("/api/"):
            given = request.headers.get("authorization", "")
            if not secrets.compare_digest(given.encode(), expected.encode()):
                message = ("missing Authorization: Bearer <token>" if not given
                           else "the bearer token is not this backend's")
                return JSONResponse({"error": {"code": "unauthorized", "message": message,
                                               "fields": [{"field": "Authorization", "message": message,
                                                           "limit": None}]}},
                                    status_code=401, headers={"WWW-Authenticate": "Bearer"})
        return await call_next(request)

    return token


def auth_required(settings: Settings) -> bool:
    return settings.api_auth == "token" or not is_loopback(settings.bind)
