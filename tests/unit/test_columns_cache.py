"""The columns saved beside a run's log (backend/runs/columns_cache.py) are the log's columns."""

import numpy as np

from backend.runs.columns_cache import ColumnCollector, cache_path, load
from runlog import RunLog
from runlog.read import read_run


def _columns(start, n):
    k = np.arange(start, start + n, dtype=np.float64)
    return {"x.measured": np.sin(k * 1e-3), "x.command": np.cos(k * 1e-3), "y.measured": k * 0.5}


def test_the_saved_columns_equal_what_the_log_reads_back(tmp_path):
    path = tmp_path / "run-1.mcap"
    collector = ColumnCollector()
    with RunLog(path, run_id="run-1", spec={}, fs=30_000.0, fsync_on_flush=False) as log:
        for start in (0, 3000, 6000):
            chunk = _columns(start, 3000)
            if start == 3000:
                chunk["x.measured"][5] = np.nan
            log.write_columns(chunk, start)
            collector.add(chunk, start)
        log.write_columns({"x.measured": _columns(9000, 500)["x.measured"]}, 9000)  # a short last chunk, one column
        collector.add({"x.measured": _columns(9000, 500)["x.measured"]}, 9000)
    collector.save(path, 30_000.0, 9500)
    from_log = read_run(path)
    columns, fs, complete = load(path)
    assert fs == 30_000.0 and complete
    assert set(columns) == set(from_log.columns)
    for name, values in from_log.columns.items():
        np.testing.assert_array_equal(columns[name], values)


def test_a_run_without_saved_columns_is_read_from_its_log_once(tmp_path):
    path = tmp_path / "run-2.mcap"
    with RunLog(path, run_id="run-2", spec={}, fs=1000.0, fsync_on_flush=False) as log:
        log.write_columns(_columns(0, 1234), 0)
    assert not cache_path(path).exists()
    first, fs, _ = load(path)
    assert cache_path(path).exists() and fs == 1000.0
    again, _, _ = load(path)
    np.testing.assert_array_equal(first["y.measured"], again["y.measured"])


def test_a_run_longer_than_the_limit_keeps_nothing_in_memory(monkeypatch, tmp_path):
    import backend.runs.columns_cache as cache

    monkeypatch.setattr(cache, "MAX_SAMPLES", 5000)
    collector = ColumnCollector()
    collector.add(_columns(0, 3000), 0)
    collector.add(_columns(3000, 3000), 3000)
    assert collector.overflowed
    collector.save(tmp_path / "run-3.mcap", 1000.0, 6000)
    assert not cache_path(tmp_path / "run-3.mcap").exists()
