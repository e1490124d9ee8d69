"""The controller protocol and the registry that turns JSON back into controllers."""

from __future__ import annotations

import math
from typing import Any, Callable, Protocol, runtime_checkable

import numpy as np

from piezolab.control._stepping import IST_K, IST_TRACKING, NON_FINITE_INPUT, non_finite_input  # noqa: F401

CONTROLLER_TYPES: dict[str, Callable[[dict[str, Any]], "Controller"]] = {}


@runtime_checkable
class Controller(Protocol):
    """One axis of a discrete controller at the stage's sample rate.

    ``step(y, r)`` receives the measured output y(k) and the reference r(k) (µm) and
    returns the command u(k) (V). It must be deterministic: the same sequence of calls
    gives the same commands bit for bit, wherever the controller runs; ``reset()`` makes
    it start over (the same calls then give the same commands again).

    **Faults.** ``step`` never returns a non-finite command. A non-finite y or r (NaN,
    ±inf: a sensor dropout, a corrupt reference) raises :class:`FloatingPointError` with
    :func:`non_finite_input`'s message *before* any state changes, so the controller is
    as it was; NaN from the controller's own arithmetic (an inverse model with no answer)
    raises it too. Every runner takes an :class:`ArithmeticError` from ``step`` as the
    controller's fault: the loop ends and the stage goes to its safe state. A compiled
    form (:mod:`piezolab.control.compiled`) reports the same faults with the same messages.
    """

    def reset(self) -> None: ...

    def step(self, y: float, r: float) -> float: ...

    # Optional, for controllers that know the whole reference in advance (preview):
    # ``hold()`` — pre-positioning starts: track the constant set-point given as r;
    # ``start_reference()`` — the run proper starts with the next step (k = 0).
    # Every runner (piezolab.control.tracking, the stage executor, the remote loop)
    # calls them through tracking.begin_hold / begin_reference.

    def to_json(self) -> dict[str, Any]: ...


def check_inputs(name: str, y: float, r: float) -> None:
    """Raise the protocol's :class:`FloatingPointError` unless y and r are both finite."""
    if not (math.isfinite(y) and math.isfinite(r)):
        raise FloatingPointError(non_finite_input(name))


def register_controller(type_name: str) -> Callable[[type], type]:
    """Class decorator: make ``type_name`` loadable by :func:`controller_from_json`."""

    def decorate(cls: type) -> type:
        CONTROLLER_TYPES[type_name] = cls.from_json
        return cls

    return decorate


def from_json_checked(cls: type, data: dict[str, Any], name: str, fields: tuple[str, ...],
                      derived: tuple[str, ...] = ()) -> Any:
    """``cls(**fields of data)``, refusing unknown fields and ``derived`` values (written by
    ``to_json`` for readers) that do not match what the rebuilt controller derives."""
    given = {key: value for key, value in data.items() if key not in ("type", *derived)}
    unknown = set(given) - set(fields)
    if unknown:
        raise ValueError(f"{name}: unknown fields {sorted(unknown)}")
    out = cls(**given)
    for key in derived:
        if key in data and data[key] != getattr(out, key):
            raise ValueError(f"{name}.{key}: {data[key]!r} does not match the model and preview ({getattr(out, key)!r})")
    return out


def controller_from_json(data: dict[str, Any]) -> Controller:
    """Rebuild a controller from :meth:`Controller.to_json` output."""
    if not isinstance(data, dict) or "type" not in data:
        raise ValueError("controller: a JSON object with a 'type' field is required")
    kind = data["type"]
    if kind not in CONTROLLER_TYPES:
        raise ValueError(f"controller.type: unknown controller {kind!r}; known: {sorted(CONTROLLER_TYPES)}")
    return CONTROLLER_TYPES[kind](data)



def resolve_preview(preview, delay: int) -> int:
    """``"delay"`` → the model's delay; an integer ≥ 0 as given."""
    if preview == "delay":
        return int(delay)
    if isinstance(preview, bool) or not isinstance(preview, int | np.integer) or preview < 0:
        raise ValueError(f"preview: 'delay' or an integer >= 0 is required, got {preview!r}")
    return int(preview)


class PreviewReference:
    """Mixin of controllers that know the reference in advance and look ``preview_samples`` ahead.

    The class sets ``reference`` (1-D array or None) and ``preview_samples``; a controller
    name for messages in ``_preview_name``; and ``_ist``, its integer state slot
    (:class:`~piezolab.control._stepping.KernelState`), where the kernel's ``_ahead`` reads
    whether it follows the reference (``IST_TRACKING``) and at which sample (``IST_K``).
    Until :meth:`start_reference` (or after :meth:`hold`) the r given to ``step`` is taken
    as held constant; after a reset the stored reference is followed from its sample 0.
    """

    _preview_name = "controller"

    def _set_preview(self, preview, delay: int, reference) -> None:
        """``preview`` ("delay" or samples ≥ 0) and the known ``reference`` (µm, finite 1-D, or None)."""
        self.delay, self.preview = delay, preview
        self.preview_samples = resolve_preview(preview, delay)
        self.reference = None if reference is None else np.array(reference, dtype=np.float64)
        if self.reference is not None and (self.reference.ndim != 1 or len(self.reference) < 1
                                           or not np.all(np.isfinite(self.reference))):
            raise ValueError(f"{self._preview_name}.reference: a finite, non-empty 1-D array (µm) is required")

    def _preview_state(self) -> list[int]:
        """The preview's entries of the integer state at rest: (IST_TRACKING, IST_K, IST_HAS_REF)."""
        has = int(self.reference is not None)
        return [has, 0, has]

    @property
    def _tracking(self) -> bool:
        return bool(self._ist[IST_TRACKING])

    @property
    def _k(self) -> int:
        return int(self._ist[IST_K])

    def hold(self) -> None:
        """From the next step on, take the r passed to ``step`` as held constant (no preview)."""
        self._ist[IST_TRACKING] = 0

    def start_reference(self) -> None:
        """From the next step on, follow ``reference`` from its sample 0 (with preview)."""
        if self.reference is None:
            raise ValueError(f"{self._preview_name}.start_reference: the controller has no reference")
        self._ist[IST_TRACKING], self._ist[IST_K] = 1, 0
