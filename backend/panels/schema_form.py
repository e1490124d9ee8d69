"""A signal type's parameter schema as a list of GUI controls, and the controls' values back as params.

This module knows nothing of viser: it reads the JSON schema ``piezolab.signals.signal_schemas()``
gives (pydantic's ``minimum`` / ``exclusiveMinimum`` / ``maximum`` / ``default`` /
``description``) and says which control each parameter gets. ``signal_panel.py`` turns
the specs into widgets.
"""

from __future__ import annotations

import math
import re
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, Literal

# A unit in a description is its last short parenthesised group that follows a space:
# "Initial (maximum) frequency f_m (Hz)" -> Hz; "Amplitude decay α (1/sample), e^(−αk)" -> 1/sample.
_UNIT_IN_DESCRIPTION = re.compile(r" \(([^()]{1,12})\)")
# A bounded float parameter's slider moves in this many steps across its range.
FLOAT_SLIDER_STEPS = 1000
# Decimals a float input accepts: enough for a thousandth of the default, at least 3, at most 12.
# (viser's number input keeps only as many typed decimals as the default has otherwise, so
# 0.009 typed over the paper's m_A = 0.01 would arrive as 0.)
RELATIVE_RESOLUTION = 1e-3
MIN_DECIMALS, MAX_DECIMALS = 3, 12


@dataclass(frozen=True)
class ControlSpec:
    """One parameter's control.

    ``kind`` is ``"slider"`` when the schema bounds the parameter on both sides (a slider
    needs both ends), otherwise ``"number"``. ``minimum`` / ``maximum`` are the widget's
    bounds; an exclusive bound of the schema (``f > 0``) becomes an inclusive widget bound,
    and :func:`piezolab.signals.design` itself rejects the bound value with its message.
    """

    name: str
    label: str
    kind: Literal["slider", "number"]
    integer: bool
    initial: float | int
    minimum: float | int | None
    maximum: float | int | None
    step: float | int | None
    hint: str
    decimals: int | None = None  # for floats: how many decimals the input takes; integers have none


def _unit(description: str) -> str | None:
    units = _UNIT_IN_DESCRIPTION.findall(description)
    return units[-1] if units else None


def float_decimals(default: float) -> int:
    """Decimals that resolve a thousandth of ``default`` (``0.01`` -> 5, ``800`` -> 3)."""
    if default == 0 or not math.isfinite(default):
        return MIN_DECIMALS
    needed = math.ceil(-math.log10(abs(default) * RELATIVE_RESOLUTION) - 1e-9)
    return min(MAX_DECIMALS, max(MIN_DECIMALS, needed))


def _number(value: Any, integer: bool) -> float | int | None:
    if value is None:
        return None
    return int(value) if integer else float(value)


def control_spec(name: str, prop: Mapping[str, Any]) -> ControlSpec:
    """The control of one schema property; raises ValueError for a type the panel cannot edit."""
    kind = prop.get("type")
    if kind not in ("number", "integer"):
        raise ValueError(f"parameter {name!r} has schema type {kind!r}; the panel edits numbers and integers only")
    integer = kind == "integer"
    description = str(prop.get("description", ""))
    unit = _unit(description)
    lower = prop.get("minimum", prop.get("exclusiveMinimum"))
    upper = prop.get("maximum", prop.get("exclusiveMaximum"))
    minimum, maximum = _number(lower, integer), _number(upper, integer)
    default = prop.get("default")
    if default is None:  # every signal parameter has a paper default; fall back to a bound, else zero
        default = minimum if minimum is not None else 0
    initial = _number(default, integer)
    bounded = minimum is not None and maximum is not None
    if bounded:
        step: float | int | None = 1 if integer else (maximum - minimum) / FLOAT_SLIDER_STEPS
    else:
        step = 1 if integer else None  # None: viser picks a step from the value's precision
    return ControlSpec(
        name=name,
        label=f"{name} ({unit})" if unit else name,
        kind="slider" if bounded else "number",
        integer=integer,
        initial=initial,
        minimum=minimum,
        maximum=maximum,
        step=step,
        hint=description or name,
        decimals=None if integer else float_decimals(initial),
    )


def control_specs(schema: Mapping[str, Any]) -> list[ControlSpec]:
    """One control per parameter of a signal type's schema, in the schema's order."""
    return [control_spec(name, prop) for name, prop in schema.get("properties", {}).items()]


def params_from_values(specs: list[ControlSpec], values: Mapping[str, float | int]) -> dict[str, float | int]:
    """The params dict a signal request carries, from the controls' current values.

    Integers stay integers (the browser sends every number as a float); a float that is
    not finite is passed on as it is, so :func:`piezolab.signals.design` names it.
    """
    params: dict[str, float | int] = {}
    for spec in specs:
        value = values[spec.name]
        if spec.integer and isinstance(value, float) and math.isfinite(value) and value.is_integer():
            value = int(value)
        params[spec.name] = value
    return params
