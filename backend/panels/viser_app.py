"""``start_panels(settings, runs)``: the viser panels, served on their own port beside the backend.

One viser server (``settings.bind:settings.viser_port``) holds both panels: the
signal-design panel in the GUI sidebar and the live 3D view of the XY stage in the scene.
Both read the run manager's events; the launch button submits to the same manager the REST
routes use. The backend starts the panels in its lifespan and closes them on the way out.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any, Protocol

import logging

import viser

from backend.config import BackendSettings
from backend.panels.signal_panel import SignalDesignPanel
from backend.panels.stage_view import StageView

log = logging.getLogger(__name__)
TITLE = "piezolab panels"
_WILDCARD_HOSTS = ("0.0.0.0", "::", "")


class RunEvents(Protocol):
    """What the panels use of ``backend.runs.manager.RunManager``."""

    def submit(self, spec: dict, *, batch: str | None = None) -> dict: ...
    def list(self, *, status=None, kind=None, stage=None, batch=None) -> list[dict]: ...
    def subscribe(self, callback: Callable[[dict], None]) -> Callable[[], None]: ...


class PanelPortInUse(RuntimeError):
    """The configured viser port is taken (viser would silently move to the next free one)."""


@dataclass
class Panels:
    """The running panels: ``url`` for the console's link, ``close()`` to stop serving."""

    url: str
    port: int
    server: viser.ViserServer
    signal_panel: SignalDesignPanel
    stage_view: StageView
    _unsubscribe: Callable[[], None] = field(repr=False, default=lambda: None)

    def close(self) -> None:
        self._unsubscribe()
        self.server.stop()


def _forward(panel_handlers: tuple[Callable[[Mapping[str, Any]], None], ...]) -> Callable[[dict], None]:
    """One subscriber for both panels. It never raises: the run manager drops a subscriber that
    does, and one bad event must not freeze the panels for the rest of the backend's life."""

    def on_event(event: dict) -> None:
        for handle in panel_handlers:
            try:
                handle(event)
            except Exception:
                log.exception("viser panels: event %s not shown", event.get("type"))

    return on_event


def start_panels(settings: BackendSettings, runs: RunEvents) -> Panels:
    """Serve the panels on ``settings.bind:settings.viser_port`` (0: any free port).

    Raises :class:`PanelPortInUse` when the port is taken: viser would otherwise try the
    next ports until one is free, and the console would link to the wrong one.
    """
    server = viser.ViserServer(host=settings.bind, port=settings.viser_port, label=TITLE, verbose=False)
    port = server.get_port()
    if settings.viser_port not in (0, port):
        server.stop()
        raise PanelPortInUse(f"viser_port = {settings.viser_port} is in use on {settings.bind}; "
                             "set PIEZOLAB_VISER_PORT to a free port (or 0 for any)")
    try:
        server.scene.set_up_direction("+z")
        signal_panel = SignalDesignPanel(server, settings, runs)
        with server.gui.add_folder("XY stage (3D view)"):
            stage_view = StageView(server)
        unsubscribe = runs.subscribe(_forward((signal_panel.handle_event, stage_view.handle_event)))
    except BaseException:
        server.stop()
        raise
    host = "127.0.0.1" if settings.bind in _WILDCARD_HOSTS else settings.bind
    return Panels(url=f"http://{host}:{port}/", port=port, server=server, signal_panel=signal_panel,
                  stage_view=stage_view, _unsubscribe=unsubscribe)
