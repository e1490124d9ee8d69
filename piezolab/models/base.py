"""The model protocol, the JSON envelope and the registry of model types.

Envelope of every serialised model::

    {"schema": "piezolab.model/1", "type": "<type name>", "params": {...},
     "fitted_on": {...} | null}

``params`` holds only JSON numbers and lists (floats survive a JSON round trip exactly,
so simulation after ``from_json`` is bit for bit the same). ``fitted_on`` records the
data and the estimator settings the model came from (Bluesky-style provenance).
"""

from __future__ import annotations

from typing import Any, Callable, Protocol, runtime_checkable

import numpy as np

SCHEMA = "piezolab.model/1"
MODEL_TYPES: dict[str, Callable[[dict[str, Any], dict[str, Any] | None], "Model"]] = {}


@runtime_checkable
class Model(Protocol):
    """A free-run simulator from command u (V) to output y (µm), or between internal signals."""

    def simulate(self, u: np.ndarray) -> np.ndarray: ...

    def to_json(self) -> dict[str, Any]: ...


def register_model(type_name: str) -> Callable[[type], type]:
    """Class decorator: the class must offer ``_from_params(params, fitted_on)``."""

    def decorate(cls: type) -> type:
        cls.model_type = type_name
        MODEL_TYPES[type_name] = cls._from_params
        return cls

    return decorate


def envelope(type_name: str, params: dict[str, Any], fitted_on: dict[str, Any] | None) -> dict[str, Any]:
    return {"schema": SCHEMA, "type": type_name, "params": params, "fitted_on": fitted_on}


def model_from_json(data: dict[str, Any]) -> Model:
    """Rebuild a model from its envelope; refuses unknown schemas and types with a clear message."""
    if not isinstance(data, dict):
        raise ValueError("model: a JSON object is required")
    if data.get("schema") != SCHEMA:
        raise ValueError(f"model.schema: expected {SCHEMA!r}, got {data.get('schema')!r}")
    kind = data.get("type")
    if kind not in MODEL_TYPES:
        raise ValueError(f"model.type: unknown model type {kind!r}; known: {sorted(MODEL_TYPES)}")
    return MODEL_TYPES[kind](data["params"], data.get("fitted_on"))
