"""Identification records: validated (u, y) pairs at a known sample rate.

Whatever the source (a stage's recorded frames, a CSV from another lab's rig, a piezolab
MCAP log), a record becomes a :class:`Dataset` only through :func:`make_dataset`, which
refuses, with the column and the row, anything an estimator would silently mis-fit:
unequal lengths, NaN, a time column that is not uniform or runs backwards, a time step
that contradicts the stated sample rate.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

MIN_SAMPLES = 10


class DatasetError(ValueError):
    """A record that cannot be used, naming the field (column) at fault."""

    def __init__(self, field: str, message: str) -> None:
        super().__init__(f"{field}: {message}")
        self.field = field


@dataclass(frozen=True)
class Dataset:
    """One record: command u (V) and measured output y (µm), sampled at fs (Hz)."""

    u: np.ndarray
    y: np.ndarray
    fs: float
    name: str = ""
    source: str = "arrays"
    meta: dict[str, Any] = field(default_factory=dict)

    @property
    def n_samples(self) -> int:
        return len(self.u)


def _column(name: str, values: Any) -> np.ndarray:
    try:
        array = np.asarray(values, dtype=np.float64)
    except (TypeError, ValueError) as error:
        raise DatasetError(name, f"values must be numbers ({error})") from None
    if array.ndim != 1:
        raise DatasetError(name, f"must be one-dimensional, got shape {array.shape}")
    bad = np.flatnonzero(~np.isfinite(array))
    if len(bad):
        raise DatasetError(name, f"row {bad[0]} is {array[bad[0]]!r}; every value must be finite ({len(bad)} are not)")
    return array


def make_dataset(u: Any, y: Any, fs: float, *, t: Any = None, k: Any = None, name: str = "",
                 source: str = "arrays", meta: dict[str, Any] | None = None,
                 rate_tolerance: float = 1e-3) -> Dataset:
    """Validate and build a :class:`Dataset`.

    ``t`` (seconds) or ``k`` (sample indices), when given, must be strictly increasing and
    uniform, with a step of 1/fs (relative tolerance ``rate_tolerance``) or 1.
    """
    if not np.isfinite(fs) or fs <= 0:
        raise DatasetError("fs", f"sample rate must be a positive number of Hz, got {fs!r}")
    u_values, y_values = _column("u", u), _column("y", y)
    if len(u_values) != len(y_values):
        raise DatasetError("y", f"has {len(y_values)} samples but u has {len(u_values)}; columns must have equal lengths")
    if len(u_values) < MIN_SAMPLES:
        raise DatasetError("u", f"has {len(u_values)} samples; at least {MIN_SAMPLES} are needed")
    if t is not None and k is not None:
        raise DatasetError("t", "give either a time column t or a sample index column k, not both")
    if t is not None or k is not None:
        column = "t" if t is not None else "k"
        values = _column(column, t if t is not None else k)
        if len(values) != len(u_values):
            raise DatasetError(column, f"has {len(values)} samples but u has {len(u_values)}")
        steps = np.diff(values)
        backwards = np.flatnonzero(steps <= 0)
        if len(backwards):
            row = int(backwards[0]) + 1
            raise DatasetError(column, f"must increase strictly; row {row} ({values[row]!r}) does not follow row {row - 1} ({values[row - 1]!r})")
        expected = 1.0 / fs if column == "t" else 1.0
        off = np.flatnonzero(np.abs(steps - expected) > rate_tolerance * expected)
        if len(off):
            row = int(off[0]) + 1
            median = float(np.median(steps))
            if abs(median - expected) > rate_tolerance * expected:
                implied = (1.0 / median) if column == "t" else fs / median
                raise DatasetError(column, f"steps of {median:g} imply {implied:g} Hz, but the stated sample rate is fs = {fs:g} Hz")
            raise DatasetError(column, f"is not uniform: step {steps[row - 1]:g} before row {row}, expected {expected:g}")
    return Dataset(u_values, y_values, float(fs), name=name, source=source, meta=dict(meta or {}))
