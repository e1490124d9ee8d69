"""The panels' launch follows the REST API's rule (backend/security.py): only from this stack's pages.

viser serves its page and its WebSocket on its own port and accepts any ``Host`` and any
``Origin``. Reading the panels is harmless; launching a run moves the stage. So a click on
the launch button counts only when the WebSocket it came on was opened with a ``Host``
this backend serves (DNS rebinding) and with the panels' own ``Origin`` (or none: no
browser). viser keeps each client's connection, whose handshake headers say both.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping

import viser

from backend.security import host_name


def connection_headers(server: viser.ViserServer, client_id: int) -> Mapping[str, str] | None:
    """The WebSocket handshake headers of viser client ``client_id`` (None once it has left).

    viser 1.1 has no public accessor: its WebSocket server keeps the live connections
    (``websockets`` ServerConnection objects, whose ``request`` is the handshake).
    """
    connection = server._websock_server._live_connections.get(client_id)  # noqa: SLF001 (see docstring)
    request = getattr(connection, "request", None)
    return None if request is None else request.headers


def launch_refusal(headers: Mapping[str, str] | None, hosts: Iterable[str]) -> str | None:
    """Why a launch from a connection with these handshake ``headers`` is refused, or None."""
    if headers is None:
        return "the panel's connection has closed"
    host = headers.get("Host", "")
    if host_name(host) not in set(hosts):
        return f"the page was opened as {host!r}, not a name this stack serves (see the allowed_hosts setting)"
    origin = headers.get("Origin")
    if origin is not None and origin not in (f"http://{host}", f"https://{host}"):
        return f"the launch came from a page of {origin!r}, not from these panels"
    return None
