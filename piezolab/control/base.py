"""The controller protocol and the registry that turns JSON back into controllers."""

from __future__ import annotations

from typing import Any, Callable, Protocol, runtime_checkable

CONTROLLER_TYPES: dict[str, Callable[[dict[str, Any]], "Controller"]] = {}


@runtime_checkable
class Controller(Protocol):
    """One axis of a discrete controller at the stage's sample rate.

    ``step(y, r)`` receives the measured output y(k) and the reference r(k) (µm) and
    returns the command u(k) (V). It must be deterministic: the same sequence of calls
    gives the same commands bit for bit, wherever the controller runs.
    """

    def reset(self) -> None: ...

    def step(self, y: float, r: float) -> float: ...

    # Optional: ``start_reference()``. A controller that knows the whole reference in
    # advance (preview) and indexes it by its own sample counter is told here that the
    # run proper starts with the next step (k = 0), e.g. after pre-positioning, during
    # which it is stepped with the constant set-point as r. Executors call it, when the
    # controller has it, right before the step of k = 0.

    def to_json(self) -> dict[str, Any]: ...


def register_controller(type_name: str) -> Callable[[type], type]:
    """Class decorator: make ``type_name`` loadable by :func:`controller_from_json`."""

    def decorate(cls: type) -> type:
        CONTROLLER_TYPES[type_name] = cls.from_json
        return cls

    return decorate


def controller_from_json(data: dict[str, Any]) -> Controller:
    """Rebuild a controller from :meth:`Controller.to_json` output."""
    if not isinstance(data, dict) or "type" not in data:
        raise ValueError("controller: a JSON object with a 'type' field is required")
    kind = data["type"]
    if kind not in CONTROLLER_TYPES:
        raise ValueError(f"controller.type: unknown controller {kind!r}; known: {sorted(CONTROLLER_TYPES)}")
    return CONTROLLER_TYPES[kind](data)


def start_reference(starters: list) -> None:
    """Call each ``start_reference`` hook (None for controllers without one): k = 0 is next."""
    for start in starters:
        if start is not None:
            start()
