"""Identified models: small frozen dataclasses with ``simulate(u)`` and a versioned JSON form.

``model_from_json`` rebuilds any of them from ``to_json()`` output; a round trip predicts
the same samples bit for bit. Every model module is imported here so that its type is
registered before any JSON is read.
"""

from piezolab.models.base import MODEL_TYPES, Model, model_from_json, register_model
from piezolab.models.lti import LTIModel
from piezolab.models.arx import ARXModel
from piezolab.models.pi import PIModel
from piezolab.models import hysteresis_models  # noqa: F401  (registers the H and H⁻¹ model types)
from piezolab.models.sandwich import SandwichModel
from piezolab.models.second_order import SecondOrderModel

__all__ = ["ARXModel", "MODEL_TYPES", "LTIModel", "Model", "PIModel", "SandwichModel", "SecondOrderModel", "model_from_json", "register_model"]
