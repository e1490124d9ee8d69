"""A tracking run's controllers, checked before the run is queued: one implementation, used by
the backend at ``POST /api/runs`` (backend/runs/controller_check.py) and by the control service
at ``runs/submit`` (services/control/service.py), so that a job sent straight on the bus is
held to the same rules as one sent through REST.

What is checked, in order, each failure a :class:`SpecProblem` naming its field:

- the stage can run the placement (capability ``colocated_loop`` / ``remote_loop``);
- each controller's type is one of the registry's (``piezolab.control.CONTROLLER_TYPES``)
  and, co-located, one the stage hosts (its ``controllers``);
- every number in a controller is finite (JSON's NaN and Infinity are refused);
- when every model it names is available (``models`` returns its JSON), it is built exactly
  as the control service builds it when the run starts (``resolve_controller`` on the same
  reference), which checks every field, the model kind the controller needs and the derived
  values. A model not available yet (a job still running, a batch's ``run:<ref>/…``) cannot
  be built with, so such a controller gets the checks above only.
"""

from __future__ import annotations

import math
import re
from collections.abc import Callable, Mapping
from typing import Any, Protocol

import numpy as np

from piezolab.control import CONTROLLER_TYPES
from services.bus.messages import StageInfo
from services.control.messages import AxisTracking
from services.control.runner import resolve_controller

MODEL_KEYS = ("model", "tuning_model")
PLACEMENT_CAPABILITY = {"colocated": "colocated_loop", "remote": "remote_loop"}
# "imc.a_f: must be …", "controller.tuning: …" -> the field after the controller's name.
_FIELD_PREFIX = re.compile(r"^(?:[a-z_]+)\.([A-Za-z_][A-Za-z0-9_.]*):\s")

# (model id, the field naming it) -> the model's JSON, or None when it is not available (yet).
ModelLookup = Callable[[str, str], dict[str, Any] | None]


class TrackingSpec(Protocol):
    """What the checks read of a run: the bus's TrackingRequest or the REST layer's TrackingRunCreate."""

    placement: str
    axes: Mapping[str, AxisTracking]


class SpecProblem(ValueError):
    """A run spec the stack will not queue: the field (dotted path) and what is wrong with it."""

    def __init__(self, field: str, message: str) -> None:
        super().__init__(f"{field}: {message}")
        self.field, self.message = field, message


def non_finite_path(value: Any, path: str) -> str | None:
    """The path of the first NaN or infinite number inside ``value`` (JSON-like), or None."""
    if isinstance(value, float) and not math.isfinite(value):
        return path
    if isinstance(value, dict):
        for key, item in value.items():
            found = non_finite_path(item, f"{path}.{key}")
            if found:
                return found
    if isinstance(value, list):
        for i, item in enumerate(value):
            found = non_finite_path(item, f"{path}.{i}")
            if found:
                return found
    return None


def check_controllers(spec: TrackingSpec, info: StageInfo, references: dict[str, np.ndarray],
                      models: ModelLookup) -> None:
    """Raise :class:`SpecProblem` for the first controller of ``spec`` the stage could not run.

    ``references``: per axis, what the stage plays (every pass)."""
    capability = PLACEMENT_CAPABILITY[spec.placement]
    if capability not in info.capabilities:
        raise SpecProblem("placement", f"stage {info.id!r} cannot run a {spec.placement} loop (its capabilities: "
                          f"{info.capabilities})")
    for axis, axis_spec in spec.axes.items():
        field = f"axes.{axis}.controller"
        controller = axis_spec.controller
        kind = controller.get("type")
        if not isinstance(kind, str) or kind not in CONTROLLER_TYPES:
            raise SpecProblem(f"{field}.type", f"{kind!r} is not a controller type; known: {sorted(CONTROLLER_TYPES)}")
        if spec.placement == "colocated" and kind not in info.controllers:
            raise SpecProblem(f"{field}.type", f"stage {info.id!r} cannot host a {kind} controller co-located; it "
                              f"hosts {info.controllers} (or use placement 'remote')")
        bad = non_finite_path(controller, field)
        if bad:
            raise SpecProblem(bad, "must be a finite number")
        resolved = dict(controller)
        available = True
        for key in MODEL_KEYS:
            if isinstance(controller.get(key), str):
                model = models(controller[key], f"{field}.{key}")
                if model is None:
                    available = False
                else:
                    resolved[key] = model
        if not available:
            continue
        one_pass = references[axis][: len(references[axis]) // axis_spec.repeat]
        try:
            resolve_controller(resolved, references[axis], None, one_pass, tune=False)
        except (ValueError, TypeError, KeyError) as error:
            raise _controller_problem(field, error) from None


def _controller_problem(field: str, error: Exception) -> SpecProblem:
    message = str(error)
    match = _FIELD_PREFIX.match(message)
    if isinstance(error, TypeError):
        # A missing or unexpected constructor argument: say so in the API's words.
        message = re.sub(r"^\w+\.__init__\(\) ", "", message)
    path = f"{field}.{match.group(1)}" if match else field
    return SpecProblem(path, message[match.end():] if match else message)
