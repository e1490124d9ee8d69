"""The one registry of identification methods and hysteresis families.

Every list of method or family names in the project reads from here: the procedure
(:func:`piezolab.identify.procedure.identify`), the ident service's job messages, the
backend's run specs and ``/models`` options, and the console (through the backend). Each
entry says what it fits and what it needs, so a new method or family is added in one place.

    from piezolab.identify.registry import METHOD_NAMES, FAMILY_NAMES, describe
"""

from __future__ import annotations

from typing import Any

from piezolab.identify.hysteresis_fit import BoucWenFit, DiscretePreisach, ExpandedInputNN, GeneralizedPI

__all__ = ["DEFAULT_METHODS", "FAMILIES", "FAMILY_CHOICES", "FAMILY_NAMES", "METHODS", "METHOD_NAMES", "describe"]

# name -> (what it is, the records it needs)
METHODS: dict[str, dict[str, Any]] = {
    "sandwich": {"description": "L1 → H → L2 (XT): structure chosen from the data, RGIA step 1, every "
                                "hysteresis family, joint refinement, the family chosen on held-out data",
                 "needs": ["degenerate", "sweep"], "options": True},
    "hammerstein": {"description": "static gain → H → L2 (XT 5.1: L1 = 1), the sandwich procedure with L1 held",
                    "needs": ["degenerate", "sweep"], "options": True},
    "hammerstein_delay": {"description": "the Hammerstein model with L1 = the identified delay z^-(d−1)",
                          "needs": ["degenerate", "sweep"], "options": True},
    "pi": {"description": "Prandtl–Ishlinskii model u → y (XT 5.1): the paper's 200-play RLS fit and "
                          "non-negative fits of 10–100 plays, the best on held-out data", "needs": ["sweep"],
           "options": False},
    "arx": {"description": "ARX(4, 4, 1) with a sensor offset", "needs": ["sweep"], "options": False},
    "second_order": {"description": "CC eq. 3's linear part m/T, c/T, k/T (an actuator's second-order model)",
                     "needs": ["sweep"], "options": True},
}
METHOD_NAMES: tuple[str, ...] = tuple(METHODS)
DEFAULT_METHODS: tuple[str, ...] = ("sandwich", "hammerstein", "pi", "arx")  # what an identification run fits

# name -> the step-2 estimator of Ĥ (each with a declared settings table, fit(w1, w2) -> self)
FAMILIES: dict[str, type] = {"nn": ExpandedInputNN, "gpi": GeneralizedPI, "bw": BoucWenFit,
                             "preisach": DiscretePreisach}
FAMILY_NAMES: tuple[str, ...] = tuple(FAMILIES)
FAMILY_CHOICES: tuple[str, ...] = ("auto", *FAMILY_NAMES)  # options.family of a sandwich fit

_FAMILY_TEXT = {"nn": "expanded-input-space network (XT eq. 24–25), Levenberg–Marquardt",
                "gpi": "generalised Prandtl–Ishlinskii: plays with a static output polynomial",
                "bw": "rate-independent Bouc–Wen",
                "preisach": "discretised Preisach: ramp hysterons on a grid over the data's range, NNLS weights"}


def describe() -> dict[str, Any]:
    """The registry as JSON: methods with what they need, families with their settings' defaults."""
    families = {}
    for name, cls in FAMILIES.items():
        estimator = cls()
        families[name] = {"description": _FAMILY_TEXT.get(name, cls.__doc__.splitlines()[0]),
                          "estimator": cls.__name__, "settings": _json(estimator.get_params())}
    return {"methods": {name: dict(entry) for name, entry in METHODS.items()},
            "default_methods": list(DEFAULT_METHODS), "families": families, "family_choices": list(FAMILY_CHOICES)}


def _json(value):
    if isinstance(value, dict):
        return {k: _json(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_json(v) for v in value]
    return value if isinstance(value, (str, int, float, bool)) or value is None else repr(value)
