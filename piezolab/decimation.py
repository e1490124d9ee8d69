"""Decimation of recorded signals for display: fewer samples, the same picture.

Two ways, for two kinds of plot (the record itself keeps every sample):

* :func:`envelope` — time plots. The record is cut into buckets; each bucket keeps
  its minimum and its maximum, so a peak one sample wide still shows (plain striding drops
  it). All columns share the x positions (each bucket's first and middle sample), and each
  column's two extremes are placed there in the order they occur: a point moves by at most
  half a bucket, under a pixel when there are two buckets per pixel or more.
* :func:`path_indices` — XY plots (y against x). Pairing the x extreme of one sample with the
  y extreme of another draws points the stage never visited, and striding a path whose speed
  varies (pre-positioning holds, then a fast chirp) wastes points where it stands and cuts
  chords where it runs. Along the path instead: a sample is kept once the path is a distance
  ``tol`` from the last kept sample (the radial-distance rule), so every dropped sample lies
  within ``tol`` of a drawn segment; ``tol`` grows until the kept samples fit ``max_points``.
"""

from __future__ import annotations

import numpy as np
from numba import njit


def with_tracking_error(columns: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """``columns`` plus ``<axis>.error`` = reference − measured (µm, XT's tracking error) for each axis
    that has both and no error column of its own: the error's envelope must be taken of the error
    itself, not computed from the envelopes of r and y (whose extremes are of different samples)."""
    out = dict(columns)
    for name in columns:
        axis, _, signal = name.partition(".")
        if signal == "reference" and f"{axis}.measured" in columns and f"{axis}.error" not in columns:
            reference, measured = np.asarray(columns[name], dtype=np.float64), np.asarray(columns[f"{axis}.measured"], dtype=np.float64)
            n = min(len(reference), len(measured))
            out[f"{axis}.error"] = reference[:n] - measured[:n]
    return out


def envelope(columns: dict[str, np.ndarray], max_points: int) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """Per column, the min and max of each bucket of ``ceil(n / (max_points // 2))`` samples (NaN where
    a bucket has no finite sample), at the shared positions returned first (sample indices).
    Records of at most ``max_points`` samples are returned whole."""
    n = max((len(v) for v in columns.values()), default=0)
    if n <= max_points:
        return np.arange(n), {name: np.asarray(v, dtype=np.float64) for name, v in columns.items()}
    size = -(-n // max(1, max_points // 2))
    buckets = -(-n // size)
    starts = np.arange(buckets) * size
    ends = np.minimum(starts + size, n)
    positions = np.empty(2 * buckets, dtype=np.int64)
    positions[0::2] = starts
    positions[1::2] = starts + (ends - starts) // 2
    out = {}
    for name, values in columns.items():
        padded = np.full(buckets * size, np.nan)
        padded[:len(values)] = np.asarray(values, dtype=np.float64)
        out[name] = _bucket_extremes(padded.reshape(buckets, size))
    return positions, out


def _bucket_extremes(rows: np.ndarray) -> np.ndarray:
    """Each row's min and max, the one that occurs first first; NaN for a row without a finite value."""
    finite = np.isfinite(rows)
    i_low = np.where(finite, rows, np.inf).argmin(axis=1)
    i_high = np.where(finite, rows, -np.inf).argmax(axis=1)
    index = np.arange(len(rows))
    lo, hi = rows[index, i_low], rows[index, i_high]
    first_is_low = i_low <= i_high
    out = np.empty(2 * len(rows))
    out[0::2] = np.where(first_is_low, lo, hi)
    out[1::2] = np.where(first_is_low, hi, lo)
    empty = ~finite.any(axis=1)
    out[0::2][empty] = np.nan
    out[1::2][empty] = np.nan
    return out


def path_indices(paths: list[tuple[np.ndarray, np.ndarray]], max_points: int) -> np.ndarray:
    """Sample indices to draw XY ``paths`` (pairs of x, y columns of one record) with at most
    ``max_points`` samples, by distance along each path: a sample is kept once it is ``tol`` away
    from the path's last kept sample, so every dropped sample lies within ``tol`` of a drawn
    segment. ``tol`` starts at the path length per point (a fast path keeps its turns, a path
    standing still keeps nothing it does not need) and grows until the union over the paths fits.
    The first and last samples are always kept; a sample with a NaN coordinate is kept (a gap)."""
    n = min((min(len(x), len(y)) for x, y in paths), default=0)
    if n <= max_points:
        return np.arange(n)
    xs = [np.asarray(x[:n], dtype=np.float64) for x, _ in paths]
    ys = [np.asarray(y[:n], dtype=np.float64) for _, y in paths]
    length = max(_path_length(x, y) for x, y in zip(xs, ys))
    tol = max(length / max_points * len(paths), 1e-12)
    while True:
        keep = np.zeros(n, dtype=bool)
        for x, y in zip(xs, ys):
            keep |= _radial_keep(x, y, tol)
        if keep.sum() <= max_points:
            return np.flatnonzero(keep)
        tol *= 1.3


def warm_up() -> None:
    """Load the compiled kernel now (numba's first call in a process costs ~1 s even from its
    cache): a server calls this at start-up so that its first XY plot does not wait for it."""
    _radial_keep(np.zeros(2), np.zeros(2), 1.0)


def _path_length(x: np.ndarray, y: np.ndarray) -> float:
    steps = np.hypot(np.diff(x), np.diff(y))
    return float(steps[np.isfinite(steps)].sum())


@njit(cache=True)
def _radial_keep(x: np.ndarray, y: np.ndarray, tol: float) -> np.ndarray:
    n = len(x)
    keep = np.zeros(n, dtype=np.bool_)
    keep[0] = True
    keep[n - 1] = True
    lx, ly = x[0], y[0]
    tol2 = tol * tol
    for i in range(1, n):
        if not (np.isfinite(x[i]) and np.isfinite(y[i])):
            keep[i] = True  # a gap: drawn as one, and the path starts again after it
            lx, ly = np.nan, np.nan
        elif not (np.isfinite(lx) and np.isfinite(ly)):
            keep[i] = True
            lx, ly = x[i], y[i]
        elif (x[i] - lx) ** 2 + (y[i] - ly) ** 2 >= tol2:
            keep[i] = True
            lx, ly = x[i], y[i]
    return keep
