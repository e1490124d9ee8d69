"""A model is fitted only where its records took the stage: a validation record that goes
beyond them is named in the report and in the REST origin's warnings, not hidden."""

from __future__ import annotations

import numpy as np

from backend.runs.provenance import origin
from piezolab.datasets import make_dataset
from piezolab.identify.procedure import identify, outside_identified_range

FS = 30000.0


def _record(u, name):
    u = np.asarray(u, dtype=np.float64)
    y = 4.0 * np.convolve(u, [0.0, 0.5, 0.3, 0.2])[: len(u)]  # a delayed linear stage, µm
    return make_dataset(u, y, FS, name=name)


def test_a_validation_record_beyond_the_identified_range_is_reported():
    t = np.arange(6000) / FS
    sweep = _record(3.0 + 2.0 * np.sin(2 * np.pi * 50 * t), "sweep")  # 1 … 5 V
    inside = _record(3.0 + 1.5 * np.sin(2 * np.pi * 70 * t), "inside")
    beyond = _record(5.0 + 4.0 * np.sin(2 * np.pi * 70 * t), "beyond")  # 1 … 9 V
    assert outside_identified_range(inside.u, [sweep]) is None
    report = identify("arx", sweep=sweep, validation=beyond).report
    outside = report["validation_outside_identified_range"]
    assert outside["identified_range_v"] == [float(sweep.u.min()), float(sweep.u.max())]
    assert 0.3 < outside["share_outside"] < 0.6 and abs(outside["max_excursion_v"] - 4.0) < 0.01
    assert "extrapolates" in outside["message"]
    assert "validation_outside_identified_range" not in identify("arx", sweep=sweep, validation=inside).report
    record = {"report": report, "model": {"fitted_on": {}}}
    assert origin(None, record)["warnings"] == [outside["message"]]
    assert origin(None, {"report": {}, "model": {}})["warnings"] == []
