"""What the console may offer, read from the registries where it is defined (``GET /api/registry``).

Identification methods and hysteresis families (``auto``, the held-out choice, first):
:mod:`piezolab.identify.registry`; controller types: :data:`piezolab.control.CONTROLLER_TYPES`. What a controller needs from a model and
the starting parameters a form shows are said once, here, in :data:`CONTROLLER_FORMS`; the
run manager refuses a model of the wrong kind with the same table.
"""

from __future__ import annotations

from typing import Any

from piezolab.control import CONTROLLER_TYPES
from piezolab.identify.registry import DEFAULT_METHODS, FAMILY_CHOICES, METHODS

# Per controller type: the model methods its "model" may come from (an empty tuple: it takes no model),
# whether it must have one, and the parameters a form starts from. The PIDs are tuned by the
# Ziegler–Nichols rule on the chosen model (piezolab.control.tuning), not given gains of one plant.
CONTROLLER_FORMS: dict[str, dict[str, Any]] = {
    "imc": {"models": ("sandwich", "hammerstein", "hammerstein_delay"), "model_required": True,
            "defaults": {"a_f": 0.355, "n": 1, "form": "two_dof", "preview": "delay", "reference": "auto",
                         "dropped_zeros": "zpetc", "h_inverse": "auto"},
            "description": "internal model control with the model's inverse (XT 5.2; a_f 0.355 sandwich, 0.517 Hammerstein)"},
    "ff_pid": {"models": ("sandwich", "hammerstein", "hammerstein_delay"), "model_required": True,
               "defaults": {"tuning": "ziegler_nichols", "preview": "delay", "reference": "auto",
                            "dropped_zeros": "zpetc", "h_inverse": "auto"},
               "description": "the model's inverse as feedforward plus a PID tuned on the model (tuning_model)"},
    "pid": {"models": ("sandwich", "hammerstein", "hammerstein_delay"), "model_required": False,
            "defaults": {"tuning": "ziegler_nichols"},
            "description": "PID; Ziegler–Nichols gains from the model, or give kp, ki, kd and no model"},
    "compound": {"models": ("second_order",), "model_required": True,
                 "defaults": {"reference": "auto"},
                 "description": "CC's feedforward + LQR + adaptive RBF, built on a second_order model (CC eq. 3)"},
}


def families() -> list[str]:
    return list(FAMILY_CHOICES)


def registry() -> dict[str, Any]:
    """The reply of ``GET /api/registry``."""
    return {
        "methods": [{"name": name, "default": name in DEFAULT_METHODS, "description": entry.get("description", ""),
                     "needs": list(entry.get("needs", []))} for name, entry in METHODS.items()],
        "families": families(),
        # In the order of CONTROLLER_FORMS (a form's first choice is its default), then any others.
        "controllers": {name: {**CONTROLLER_FORMS.get(name, {"models": (), "model_required": False, "defaults": {},
                                                             "description": ""})}
                        for name in sorted(CONTROLLER_TYPES, key=lambda t: (list(CONTROLLER_FORMS) + [t]).index(t))},
    }


def wrong_model_kind(controller_type: str, method: str | None) -> str | None:
    """Why a model identified by ``method`` cannot serve a ``controller_type`` controller (None: it can)."""
    form = CONTROLLER_FORMS.get(controller_type)
    if form is None or method is None or not form["models"] or method in form["models"]:
        return None
    return (f"is a {method} model; a {controller_type} controller needs a "
            f"{' or '.join(form['models'])} model")
