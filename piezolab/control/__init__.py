"""Controllers: small objects with ``reset()`` and ``step(y, r) -> u``, serialisable to JSON.

The stage's co-located executor rebuilds a controller from its JSON with
:func:`controller_from_json` and runs it sample by sample beside the plant. Every
controller module is imported here so that its type is registered.
"""

from piezolab.control.base import CONTROLLER_TYPES, Controller, controller_from_json, register_controller
from piezolab.control.certificate import Certificate, certificate_for, inside_bound, theorem1
from piezolab.control.compound import CompoundController
from piezolab.control.feedforward import FeedforwardPID
from piezolab.control.imc import IMCController
from piezolab.control.pid import PID
from piezolab.control.tracking import PrePositioner, TrackingRecord, run_tracking
from piezolab.control.tuning import ZieglerNichols, ziegler_nichols

__all__ = ["CONTROLLER_TYPES", "Certificate", "CompoundController", "Controller", "FeedforwardPID", "IMCController",
           "PID", "PrePositioner", "TrackingRecord", "ZieglerNichols", "certificate_for", "controller_from_json",
           "inside_bound", "register_controller", "run_tracking", "theorem1",
           "ziegler_nichols"]
