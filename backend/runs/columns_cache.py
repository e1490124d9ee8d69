"""A finished run's columns beside its log, for the console's plots (``<id>.columns.npz``).

Reading a run back from its MCAP log walks every chunk (zstd) and every block's JSON: ~10 s
for 300,000 samples of two axes on this machine, so a run page waited that long for its
plots. The log stays the record; the samples it was written from are also kept in memory
while the run records (up to :data:`MAX_SAMPLES` rows) and saved as one ``.npz`` when the log
is closed, which loads in milliseconds. A run without one (older, longer, or a crash) is
read from its log, and the ``.npz`` written then, for the next view.
"""

from __future__ import annotations

import io
import json
from pathlib import Path

import numpy as np

from services.files import atomic_write
from runlog.read import read_run

MAX_SAMPLES = 2_000_000  # rows kept in memory while recording (10 columns: 160 MB at most)


def cache_path(log_path: Path) -> Path:
    return log_path.with_suffix(".columns.npz")


class ColumnCollector:
    """The chunks a run records, kept to be saved beside the log when it closes."""

    def __init__(self) -> None:
        self._chunks: list[tuple[int, dict[str, np.ndarray]]] = []
        self.overflowed = False

    def add(self, columns: dict[str, np.ndarray], start: int) -> None:
        if self.overflowed:
            return
        length = max((len(v) for v in columns.values()), default=0)
        if start + length > MAX_SAMPLES:
            self.overflowed, self._chunks = True, []
            return
        self._chunks.append((start, {name: np.array(v, dtype=np.float64) for name, v in columns.items()}))

    def save(self, log_path: Path, fs: float, n_samples: int) -> None:
        """Write the columns as the log reader returns them: each as long as its last recorded row
        (at most ``n_samples``), NaN where nothing was recorded."""
        if self.overflowed:
            return
        lengths: dict[str, int] = {}
        for start, chunk in self._chunks:
            for name, values in chunk.items():
                lengths[name] = min(n_samples, max(lengths.get(name, 0), start + len(values)))
        columns = {name: np.full(length, np.nan) for name, length in sorted(lengths.items())}
        for start, chunk in self._chunks:
            for name, values in chunk.items():
                end = min(len(columns[name]), start + len(values))
                columns[name][start:end] = values[:end - start]
        self._chunks = []  # saved: the rows leave memory before the run is announced ended (and trimmed)
        _write(cache_path(log_path), columns, fs)


def load(log_path: Path, names: set[str] | None = None) -> tuple[dict[str, np.ndarray], float, bool]:
    """The columns of a finished run's log (only those in ``names`` that it has, when given: an
    ``.npz`` member is read only when asked for), its sample rate and whether the log is complete."""
    path = cache_path(log_path)
    if path.exists() and path.stat().st_mtime >= log_path.stat().st_mtime:
        with np.load(path) as arrays:
            meta = json.loads(bytes(arrays["__meta__"]).decode())
            chosen = [name for name in arrays.files if name != "__meta__" and (names is None or name in names)]
            return {name: arrays[name] for name in chosen}, meta["fs"], meta["complete"]
    data = read_run(log_path)
    columns = {name: np.asarray(values, dtype=np.float64) for name, values in data.columns.items()}
    _write(path, columns, data.fs or 0.0, complete=data.complete)
    return ({name: v for name, v in columns.items() if names is None or name in names}, data.fs or 0.0,
            data.complete)


def _write(path: Path, columns: dict[str, np.ndarray], fs: float, complete: bool = True) -> None:
    buffer = io.BytesIO()
    meta = np.frombuffer(json.dumps({"fs": fs, "complete": complete}).encode(), dtype=np.uint8)
    np.savez(buffer, __meta__=meta, **columns)
    atomic_write(path, buffer.getvalue())
