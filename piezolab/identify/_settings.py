"""Settings limits of the identification estimators, declared in one table per class.

scikit-learn's shape: ``__init__`` stores keyword-only settings, ``fit`` calls
:func:`validate_settings`, which checks each against its :class:`Limit` and raises a
:class:`SettingsError` naming the field.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from numbers import Integral, Real

import numpy as np


class NotFittedError(ValueError, AttributeError):
    """An estimator used before ``fit`` (like scikit-learn's: a ValueError and an AttributeError).

    The one such error of every identification estimator (step 1, the hysteresis families,
    the baselines, the second-order actuator)."""


class SettingsError(ValueError):
    """A setting outside its limit; ``field`` names it, ``limit`` states the bound."""

    def __init__(self, owner: str, field: str, message: str, limit: str) -> None:
        super().__init__(f"{owner}.{field}: {message}")
        self.field = field
        self.limit = limit


@dataclass(frozen=True)
class Limit:
    """``kind`` is "int", "real" or "bool"; ``low``/``high`` bounds, open unless ``*_closed``."""

    kind: str
    low: float = -math.inf
    high: float = math.inf
    low_closed: bool = True
    high_closed: bool = True

    def describe(self) -> str:
        if self.kind == "bool":
            return "True or False"
        left = "[" if self.low_closed else "("
        right = "]" if self.high_closed else ")"
        return f"an {'integer' if self.kind == 'int' else 'finite number'} in {left}{self.low:g}, {self.high:g}{right}"

    def accepts(self, value) -> bool:
        if self.kind == "bool" or isinstance(value, bool):
            return self.kind == "bool" and isinstance(value, bool | np.bool_)
        if self.kind == "int" and not isinstance(value, Integral | np.integer):
            return False
        if not isinstance(value, Real | np.floating | np.integer) or not math.isfinite(value):
            return False
        above = value >= self.low if self.low_closed else value > self.low
        below = value <= self.high if self.high_closed else value < self.high
        return above and below


def validate_settings(estimator, limits: dict[str, Limit]) -> None:
    """Check every setting named in ``limits``; raise on the first one outside."""
    owner = type(estimator).__name__
    for name, limit in limits.items():
        value = getattr(estimator, name)
        if not limit.accepts(value):
            raise SettingsError(owner, name, f"must be {limit.describe()}, got {value!r}",
                                limit.describe())


def check_record(owner: str, u, y, min_samples: int) -> tuple[np.ndarray, np.ndarray]:
    """u, y as equal-length finite 1-D float arrays of at least ``min_samples``."""
    u = np.asarray(u, dtype=np.float64)
    y = np.asarray(y, dtype=np.float64)
    for name, x in (("u", u), ("y", y)):
        if x.ndim != 1:
            raise ValueError(f"{owner}.fit: {name} must be one-dimensional, got shape {x.shape}")
        if not np.all(np.isfinite(x)):
            raise ValueError(f"{owner}.fit: {name} has non-finite samples, first at "
                             f"{int(np.flatnonzero(~np.isfinite(x))[0])}")
    if len(u) != len(y):
        raise ValueError(f"{owner}.fit: u and y must have the same length, got {len(u)} and {len(y)}")
    if len(u) < min_samples:
        raise ValueError(f"{owner}.fit: the record needs at least {min_samples} samples for these "
                         f"orders, got {len(u)}")
    return u, y
