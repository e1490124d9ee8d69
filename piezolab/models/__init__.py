"""Identified models: small frozen dataclasses with ``simulate(u)`` and a versioned JSON form.

``model_from_json`` rebuilds any of them from ``to_json()`` output; a round trip predicts
the same samples bit for bit.
"""

from piezolab.models.base import MODEL_TYPES, Model, model_from_json, register_model
from piezolab.models.lti import LTIModel

__all__ = ["MODEL_TYPES", "LTIModel", "Model", "model_from_json", "register_model"]
