"""Who may talk to the backend from a browser: the Host, Origin and content-type guard.

A stage moves hardware, so a web page the operator happens to have open must not be able
to start or abort runs. Three checks, one pure ASGI middleware (it sees HTTP and WebSocket
requests alike, before any route):

- **Host** (DNS rebinding): the ``Host`` header must name this backend: a loopback name
  (``127.0.0.1``, ``localhost``, ``::1``), the address it is bound to, or one of the
  ``allowed_hosts`` setting. A page on ``attacker.example`` whose name the attacker
  re-points at 127.0.0.1 sends ``Host: attacker.example`` and is refused (421).
- **Origin**: a mutating request (POST, PUT, PATCH, DELETE under ``/api/``) is accepted
  with a valid bearer token, or from the console's own origin (``Origin`` equal to
  ``http(s)://<Host>``: the console is served by this backend). A browser sends ``Origin``
  on every cross-origin POST and WebSocket, so a foreign origin is refused (403). Without
  a token, a request with no ``Origin`` at all comes from no browser (a script, the CLI,
  a batch); it is accepted on loopback with ``api_auth = "auto"`` (such a process could
  read ``<data_dir>/api-token`` anyway). Where the token is required (beyond loopback,
  or ``api_auth = "token"``) only the token counts: off loopback any client can write any
  ``Origin``. WebSockets
  are reads: they need an own (or no) ``Origin``, and the token where reads need one
  (never, today).
- **Content type**: a mutating request with a body must say ``application/json`` (the
  batch route also takes TOML, the dataset upload multipart). A cross-site page can send
  ``text/plain`` or a form without asking the server first (a "simple" request); a JSON
  content type makes the browser ask (CORS pre-flight), and the answer is no.
"""

from __future__ import annotations

import ipaddress
import json
import secrets
from collections.abc import Awaitable, Callable, Iterable
from typing import Any

from backend.config import BackendSettings

MUTATING = frozenset({"POST", "PUT", "PATCH", "DELETE"})
LOOPBACK_NAMES = frozenset({"127.0.0.1", "localhost", "::1"})
WILDCARD_BINDS = frozenset({"0.0.0.0", "::", ""})
JSON = "application/json"
# Routes whose body may be something other than JSON (path prefix -> media types besides JSON).
OTHER_BODY_TYPES: dict[str, frozenset[str]] = {
    "/api/batches": frozenset({"application/toml", "text/toml"}),
    "/api/datasets": frozenset({"multipart/form-data"}),
}

Scope = dict[str, Any]
Receive = Callable[[], Awaitable[dict[str, Any]]]
Send = Callable[[dict[str, Any]], Awaitable[None]]


def allowed_hosts(settings: BackendSettings) -> frozenset[str]:
    """The host names (without port) a request may address this backend by."""
    names = set(LOOPBACK_NAMES) | {name.lower() for name in settings.allowed_hosts}
    if settings.bind not in WILDCARD_BINDS:
        names.add(settings.bind.lower())
    return frozenset(names)


def host_name(host_header: str) -> str | None:
    """``"127.0.0.1:8600"`` -> ``"127.0.0.1"``, ``"[::1]:8600"`` -> ``"::1"``; None when malformed."""
    host = host_header.strip().lower()
    if host.startswith("["):
        end = host.find("]")
        rest = host[end + 1:] if end > 0 else None
        if rest is None or (rest and not (rest.startswith(":") and _is_port(rest[1:]))):
            return None
        name = host[1:end]
        try:
            ipaddress.IPv6Address(name)
        except ValueError:
            return None
        return name
    name, colon, port = host.partition(":")
    if not name or (colon and not _is_port(port)):
        return None
    return name


def _is_port(text: str) -> bool:
    return text.isdigit() and 0 < int(text) < 65536


def media_type(content_type: str) -> str:
    return content_type.split(";", 1)[0].strip().lower()


def _body_types(path: str) -> frozenset[str]:
    for prefix, types in OTHER_BODY_TYPES.items():
        if path == prefix or path.startswith(prefix + "/"):
            return types | {JSON}
    return frozenset({JSON})


def _is_json(kind: str) -> bool:
    # application/json, and the structured-syntax suffix (application/problem+json, …)
    return kind == JSON or (kind.startswith("application/") and kind.endswith("+json"))


class RequestGuard:
    """The ASGI middleware of the module docstring.

    ``token``: the bearer token this backend accepts (None: none exists, so only the
    Origin rule applies). ``token_required``: every mutating request needs the token,
    whatever its origin (the backend listens beyond loopback, or ``api_auth = "token"``).
    """

    def __init__(self, app: Callable, *, hosts: Iterable[str], token: str | None, token_required: bool) -> None:
        self.app = app
        self.hosts = frozenset(hosts)
        self.expected = f"Bearer {token}".encode() if token else None
        self.token_required = token_required

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] not in ("http", "websocket"):
            await self.app(scope, receive, send)
            return
        headers = _headers(scope)
        refusal = self._refusal(scope, headers)
        if refusal is None:
            await self.app(scope, receive, send)
            return
        status, code, field, message, extra = refusal
        if scope["type"] == "websocket":
            await receive()  # websocket.connect
            if "websocket.http.response" in scope.get("extensions", {}):
                # The ASGI denial response: the handshake gets the same status and body as HTTP
                # (421 for a Host this backend does not serve, 403 for a foreign Origin).
                await _send_error(send, status, code, field, message, extra, kind="websocket.http.response")
            else:  # a server without it answers a handshake closed before accepting with 403
                await send({"type": "websocket.close", "code": 1008, "reason": message[:120]})
            return
        await _send_error(send, status, code, field, message, extra)

    def _refusal(self, scope: Scope, headers: dict[str, str]) -> tuple[int, str, str, str, dict[str, str]] | None:
        name = host_name(headers.get("host", ""))
        if name is None or name not in self.hosts:
            return (421, "misdirected_request", "Host",
                    f"Host {headers.get('host', '')!r} is not a name this backend serves "
                    f"(loopback, its bind address, or the allowed_hosts setting)", {})
        origin = headers.get("origin")
        own = origin is not None and origin in (f"http://{headers['host']}", f"https://{headers['host']}")
        if scope["type"] == "websocket":
            if origin is not None and not own:
                return 403, "forbidden", "Origin", f"Origin {origin!r} is not this backend's console", {}
            return None
        if scope["method"] not in MUTATING or not scope["path"].startswith("/api/"):
            return None
        if _has_body(headers):
            kind = media_type(headers.get("content-type", ""))
            accepted = _body_types(scope["path"])
            if not (_is_json(kind) or kind in accepted):
                return (415, "unsupported_media_type", "Content-Type",
                        f"Content-Type {kind or 'missing'!r}: this endpoint takes {', '.join(sorted(accepted))}", {})
        given = headers.get("authorization")
        if given is not None and self.expected is not None:
            if secrets.compare_digest(given.encode(), self.expected):
                return None
            return 401, "unauthorized", "Authorization", "the bearer token is not this backend's", {
                "www-authenticate": "Bearer"}
        if origin is not None and not own:
            return 403, "forbidden", "Origin", f"Origin {origin!r} is not this backend's console; send the bearer token", {}
        if self.token_required:
            # Beyond loopback anyone on the network can write any Origin (it protects from
            # browsers only): there the token is the one proof, the console's origin too.
            return 401, "unauthorized", "Authorization", "missing Authorization: Bearer <token>", {
                "www-authenticate": "Bearer"}
        return None


def _headers(scope: Scope) -> dict[str, str]:
    out: dict[str, str] = {}
    for key, value in scope.get("headers", ()):
        out.setdefault(key.decode("latin-1").lower(), value.decode("latin-1"))
    return out


def _has_body(headers: dict[str, str]) -> bool:
    length = headers.get("content-length")
    if length is not None:
        return not (length.strip().isdigit() and int(length) == 0)
    return "transfer-encoding" in headers


async def _send_error(send: Send, status: int, code: str, field: str, message: str, extra: dict[str, str],
                      kind: str = "http.response") -> None:
    body = json.dumps({"error": {"code": code, "message": message,
                                 "fields": [{"field": field, "message": message, "limit": None}]}}).encode()
    headers = [(b"content-type", b"application/json"), (b"content-length", str(len(body)).encode())]
    headers += [(key.encode(), value.encode()) for key, value in extra.items()]
    await send({"type": f"{kind}.start", "status": status, "headers": headers})
    await send({"type": f"{kind}.body", "body": body})
