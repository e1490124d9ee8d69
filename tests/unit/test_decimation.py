"""Decimation for display (piezolab/decimation.py): time plots keep every peak, XY paths keep
their shape (no chords the stage never followed)."""

import numpy as np
import pytest

from piezolab.decimation import envelope, path_indices, with_tracking_error


def test_a_short_record_comes_whole():
    k, out = envelope({"x.measured": np.arange(10.0)}, 100)
    assert list(k) == list(range(10)) and list(out["x.measured"]) == list(range(10))


def test_the_envelope_keeps_a_one_sample_peak_that_striding_drops():
    values = np.zeros(300_000)
    values[123_457] = 5.0
    values[200_001] = -3.0
    k, out = envelope({"x.error": values}, 4000)
    assert len(k) == len(out["x.error"]) <= 4000
    assert out["x.error"].max() == 5.0 and out["x.error"].min() == -3.0
    assert values[::75].max() == 0.0  # what every 75th sample (4000 points) shows
    # The peak is drawn in its own bucket: its position is within one bucket of the sample.
    at = int(np.argmax(out["x.error"]))
    assert abs(k[at] - 123_457) <= 150


def test_the_envelope_draws_the_extremes_in_the_order_they_occur_and_nan_for_empty_buckets():
    rising = np.linspace(0.0, 1.0, 10_000)
    falling = rising[::-1].copy()
    gap = rising.copy()
    gap[:5000] = np.nan
    _, out = envelope({"up": rising, "down": falling, "gap": gap}, 100)
    assert out["up"][0] < out["up"][1] and out["down"][0] > out["down"][1]
    assert np.isnan(out["gap"][0]) and np.isnan(out["gap"][1]) and np.isfinite(out["gap"][-1])


def _distance_to_polyline(x, y, kept):
    """For every sample, its distance to the segment between the kept samples around it."""
    right = np.clip(np.searchsorted(kept, np.arange(len(x)), side="left"), 1, len(kept) - 1)
    a, b = kept[right - 1], kept[right]
    ax, ay, bx, by = x[a], y[a], x[b], y[b]
    dx, dy = bx - ax, by - ay
    length2 = np.maximum(dx * dx + dy * dy, 1e-300)
    t = np.clip(((x - ax) * dx + (y - ay) * dy) / length2, 0.0, 1.0)
    return np.hypot(x - (ax + t * dx), y - (ay + t * dy))


def _worst(x, y, kept):
    return _distance_to_polyline(x, y, np.asarray(kept)).max()


def test_an_xy_path_keeps_its_shape_where_striding_cuts_chords():
    # A run as the stage plays it: held still while it pre-positions (half the record), then a
    # fast spiral (150 turns) — striding spends half its points on the hold and cuts chords.
    n = 300_000
    phase = np.concatenate([np.zeros(n // 2), np.linspace(0.0, 2 * np.pi * 150, n - n // 2)])
    radius = 10.0 + 5.0 * np.sin(phase * 0.013)
    x, y = radius * np.cos(phase), radius * np.sin(phase)
    kept = path_indices([(x, y)], 20_000)
    assert len(kept) <= 20_000 and kept[0] == 0 and kept[-1] == n - 1
    stride = np.append(np.arange(0, n, -(-n // 20_000)), n - 1)
    assert _worst(x, y, kept) < 0.5 * _worst(x, y, stride)
    assert _worst(x, y, kept) < 0.01  # µm-scale path: well under a pixel of a 640 px plot (30 µm / 640)


def test_the_path_is_the_union_over_its_series_and_keeps_nan_gaps():
    n = 50_000
    t = np.linspace(0, 20 * np.pi, n)
    x, y = np.cos(t), np.sin(t)
    xr, yr = np.cos(t + 0.1), np.sin(t + 0.1)
    x[1000] = np.nan
    kept = path_indices([(x, y), (xr, yr)], 20_000)
    assert 1000 in kept and 1001 in kept and len(kept) <= 20_000
    for px, py in ((x, y), (xr, yr)):
        finite = np.isfinite(px)
        assert _distance_to_polyline(np.where(finite, px, 0), np.where(finite, py, 0), kept)[2000:].max() < 0.01


def test_the_tracking_error_is_derived_before_its_envelope_is_taken():
    n = 100_000
    k = np.arange(n)
    reference = np.sin(k * 1e-2)
    measured = reference - 0.01 * np.cos(k * 0.37)  # an error oscillating far faster than r
    columns = with_tracking_error({"x.reference": reference, "x.measured": measured, "y.measured": measured})
    assert set(columns) == {"x.reference", "x.measured", "x.error", "y.measured"}  # y has no reference
    _, out = envelope(columns, 2000)
    assert out["x.error"].max() == pytest.approx(0.01, abs=1e-6)
    # r − y of the envelopes would be off by the signal's swing within a bucket, not the error's.
    assert np.abs(out["x.reference"] - out["x.measured"]).max() > 0.03
