"""viser panels served beside the backend: signal design with a launch button, and a live 3D view of the XY stage.

``start_panels(settings, runs)`` (viser_app.py) is the one entry point; the backend calls it
in its lifespan with its run manager.
"""

from backend.panels.viser_app import PanelPortInUse, Panels, start_panels

__all__ = ["PanelPortInUse", "Panels", "start_panels"]
