"""Controllers: small objects with ``reset()`` and ``step(y, r) -> u``, serialisable to JSON.

The stage's co-located executor rebuilds a controller from its JSON with
:func:`controller_from_json` and runs it sample by sample beside the plant.
"""

from piezolab.control.base import CONTROLLER_TYPES, Controller, controller_from_json, register_controller
from piezolab.control.pid import PID

__all__ = ["CONTROLLER_TYPES", "Controller", "PID", "controller_from_json", "register_controller"]
