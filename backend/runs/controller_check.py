"""A tracking run's controllers, checked at submission (``POST /api/runs``, batches): the
stack's one implementation (services/control/checks.py, also the control service's check of
``runs/submit``), its problems turned into the API's 422 naming the field."""

from __future__ import annotations

import numpy as np

from backend.errors import ApiError, FieldErrorBody
from backend.runs.schemas import TrackingRunCreate
from services.bus.messages import StageInfo
from services.control import checks
from services.control.checks import ModelLookup


def check_controllers(spec: TrackingRunCreate, info: StageInfo, references: dict[str, np.ndarray],
                      model_json: ModelLookup) -> None:
    """Raise a 422 naming the field of the first controller the run could not run with."""
    try:
        checks.check_controllers(spec, info, references, model_json)
    except checks.SpecProblem as problem:
        raise ApiError(422, "validation_error", str(problem),
                       [FieldErrorBody(field=problem.field, message=problem.message)]) from None
