"""A tracking run's controllers, checked at submission as the control service will build them.

The control service turns each axis' controller JSON into a controller only when the run
starts (services/control/runner.py ``resolve_controller``). Checked here first, so that a
bad spec is a 422 naming its field instead of a queued run that fails later:

- the type is one of the controller registry's (``piezolab.control.CONTROLLER_TYPES``);
- the stage can host it: the placement's capability (``colocated_loop`` / ``remote_loop``)
  and, co-located, the type among the stage's ``controllers``;
- every number in it is finite (JSON's NaN and Infinity are refused before anything else);
- when every model it names is ready, it is built exactly as the control service builds it
  (the same ``resolve_controller`` on the same reference), which checks every field, the
  model kind the controller needs (a compound controller's ``second_order``, an IMC's
  sandwich or Hammerstein) and the derived values. A model that is not ready yet (a job
  still running, or a batch's ``run:<ref>/…`` from an earlier run) cannot be built with,
  so such a controller gets the first three checks only.
"""

from __future__ import annotations

import math
import re
from collections.abc import Callable
from typing import Any

import numpy as np

from backend.errors import ApiError, FieldErrorBody
from backend.runs.plan import invalid
from backend.runs.schemas import TrackingRunCreate
from piezolab.control import CONTROLLER_TYPES
from services.bus.messages import StageInfo
from services.control.runner import resolve_controller

MODEL_KEYS = ("model", "tuning_model")
PLACEMENT_CAPABILITY = {"colocated": "colocated_loop", "remote": "remote_loop"}
# "imc.a_f: must be …", "controller.tuning: …" -> the field after the controller's name.
_FIELD_PREFIX = re.compile(r"^(?:[a-z_]+)\.([A-Za-z_][A-Za-z0-9_.]*):\s")

# model id -> the model's JSON, or None when it is not ready to build with (yet).
ModelLookup = Callable[[str, str], dict[str, Any] | None]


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


def check_controllers(spec: TrackingRunCreate, info: StageInfo, references: dict[str, np.ndarray],
                      model_json: ModelLookup) -> None:
    """Raise a 422 naming the field of the first controller the run could not run with."""
    capability = PLACEMENT_CAPABILITY[spec.placement]
    if capability not in info.capabilities:
        raise invalid("placement", f"stage {info.id!r} cannot run a {spec.placement} loop (its capabilities: "
                      f"{info.capabilities})")
    for axis, axis_spec in spec.axes.items():
        field = f"axes.{axis}.controller"
        controller = axis_spec.controller
        kind = controller.get("type")
        if not isinstance(kind, str) or kind not in CONTROLLER_TYPES:
            raise invalid(f"{field}.type", f"{kind!r} is not a controller type; known: {sorted(CONTROLLER_TYPES)}")
        if spec.placement == "colocated" and kind not in info.controllers:
            raise invalid(f"{field}.type", f"stage {info.id!r} cannot host a {kind} controller co-located; it hosts "
                          f"{info.controllers} (or use placement 'remote')")
        bad = non_finite_path(controller, field)
        if bad:
            raise invalid(bad, "must be a finite number")
        resolved = dict(controller)
        ready = True
        for key in MODEL_KEYS:
            if isinstance(controller.get(key), str):
                model = model_json(controller[key], f"{field}.{key}")
                if model is None:
                    ready = False
                else:
                    resolved[key] = model
        if not ready:
            continue
        one_pass = references[axis][: len(references[axis]) // axis_spec.repeat]
        try:
            resolve_controller(resolved, references[axis], None, one_pass)
        except (ValueError, TypeError, KeyError) as error:
            raise _controller_error(field, error) from None


def _controller_error(field: str, error: Exception) -> ApiError:
    message = str(error)
    match = _FIELD_PREFIX.match(message)
    if isinstance(error, TypeError):
        # A missing or unexpected constructor argument: say so in the API's words.
        message = re.sub(r"^\w+\.__init__\(\) ", "", message)
    path = f"{field}.{match.group(1)}" if match else field
    detail = message[match.end():] if match else message
    return ApiError(422, "validation_error", f"{path}: {detail}", [FieldErrorBody(field=path, message=detail)])
