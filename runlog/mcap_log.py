"""Run logs: one MCAP file per run, written while the run goes (docs/mcap-layout.md).

``RunLog`` turns the stage's columns (``<axis>.<signal>``, as in services/bus/frames.py)
into JSON messages on per-axis topics, with a JSON Schema per topic, zstd chunks, a ``run``
metadata record and model attachments. Every signal is written twice:

* ``/<axis>/<topic>/block``: ``{"k0", "dt", "values": [...]}``, at most ``block_samples``
  samples per message. Cheap to write and to read; the reader rebuilds columns from these.
* ``/<axis>/<topic>``: ``{"k", "value"}``, one message per sample, what Foxglove's Plot
  panel draws against its timeline (numbers space-padded to a fixed width, which JSON
  allows); turn it off with ``per_sample=False``.

The records are encoded many at a time (runlog/encode.py: no Python call per
sample or per value) and written by runlog/mcap_file.py, since mcap's own writer
takes one message per Python call (~4.5 µs each: 12 messages a sample of a two-axis run).

A message's log and publish times are the sample time ``t0_ns + round(k * 1e9 / fs)``.
The current chunk is closed and flushed (and fsynced) at least every ``flush_interval_s``
while the log is open, so a writer killed mid-run loses at most about that much.
"""

from __future__ import annotations

import dataclasses
import importlib.metadata
import json
import math
import os
import re
import threading
import time
from pathlib import Path
from typing import Any, Mapping

import mcap
import numpy as np

from runlog.encode import Topic, encode_rows
from runlog.mcap_file import McapFile

LAYOUT = "piezolab.mcap/1"
JSON_SCHEMA_DIALECT = "https://json-schema.org/draft/2020-12/schema"

# Column signal -> topic name under /<axis>/ (anything else is a true internal signal).
SIGNAL_TOPICS = {"command": "command", "applied": "applied", "measured": "position",
                 "reference": "reference", "error": "error"}
TOPIC_SIGNALS = {topic: signal for signal, topic in SIGNAL_TOPICS.items()}
UNITS = {"command": "V", "applied": "V", "measured": "um", "reference": "um", "error": "um"}
PREDICTION = "prediction/"  # column "<axis>.prediction/<model>" -> topic /<axis>/prediction/<model>
INTERNAL = "internal"
BLOCK = "block"
EVENTS_TOPIC = "/events"
# Per-sample messages (what Foxglove's Plot panel draws) take ~3x the bytes of the blocks,
# and reading a log back decompresses them too (the console's plots of a finished run);
# past this many samples a log has blocks only (the reader and our tools need nothing else).
PER_SAMPLE_LIMIT = 200_000
PROGRESS_TOPIC = "/progress"
MODEL_MEDIA_TYPE = "application/json"
ENCODE_ROWS = 50_000  # rows encoded at a time (rounded to whole blocks): ~1.6 MB of number texts per column

_NAME = re.compile(r"[A-Za-z0-9_][A-Za-z0-9_.-]*")  # model names
_FIELD = re.compile(r"[A-Za-z_][A-Za-z0-9_]*")  # axes and internal signal names


def software_version() -> str:
    try:
        return importlib.metadata.version("piezolab")
    except importlib.metadata.PackageNotFoundError:
        return "unknown"


def sample_time_ns(t0_ns: int, k: int | np.ndarray, fs: float) -> Any:
    """Log time of sample k: ``t0_ns + round(k * 1e9 / fs)`` (ties to even), as int or int64 array."""
    if isinstance(k, np.ndarray):
        return t0_ns + np.rint(k.astype(np.float64) * 1e9 / fs).astype(np.int64)
    return t0_ns + round(float(k) * 1e9 / fs)


# -- JSON Schemas (only what Foxglove's parser accepts: one type per field, nested
#    objects with "properties", arrays of numbers) ------------------------------------
def _schema(title: str, description: str, properties: dict[str, Any]) -> dict[str, Any]:
    return {"$schema": JSON_SCHEMA_DIALECT, "title": title, "description": description, "type": "object",
            "properties": properties, "required": list(properties)}


_K = {"type": "integer", "minimum": 0, "description": "sample index k (time = t0 + k/fs)"}
_K0 = {"type": "integer", "minimum": 0, "description": "sample index of values[0]"}
_DT = {"type": "number", "description": "sample period 1/fs, s"}
_VALUE_NOTE = "a NaN sample is written as null, +-infinity as +-1e999"
SAMPLE_SCHEMA = _schema("piezolab.Sample", "One sample of one signal.",
                        {"k": _K, "value": {"type": "number", "description": _VALUE_NOTE}})
BLOCK_SCHEMA = _schema("piezolab.SampleBlock", "Consecutive samples k0, k0+1, ... of one signal.",
                       {"k0": _K0, "dt": _DT, "values": {"type": "array", "items": {"type": "number"},
                                                         "description": _VALUE_NOTE}})
EVENT_SCHEMA = _schema("piezolab.RunEvent", "A change of the run's state.", {
    "k": {"type": "integer", "minimum": 0, "description": "samples written when the event happened"},
    "state": {"type": "string"}, "reason": {"type": "string", "description": "empty when none was given"},
    "wall_time_s": {"type": "number", "description": "Unix time of the event, s"}})
PROGRESS_SCHEMA = _schema("piezolab.RunProgress", "How far the run has got.", {
    "k": {"type": "integer", "minimum": 0, "description": "samples written so far"},
    "done": {"type": "number"}, "total": {"type": "number"},
    "fraction": {"type": "number", "description": "done / total (0 when total is 0)"},
    "wall_time_s": {"type": "number", "description": "Unix time, s"}})


def internal_schema(fields: list[str]) -> dict[str, Any]:
    return _schema("piezolab.InternalSample", "True internal signals of a simulated stage at sample k.",
                   {"k": _K, **{name: {"type": "number", "description": _VALUE_NOTE} for name in fields}})


def internal_block_schema(fields: list[str]) -> dict[str, Any]:
    values = {"type": "object", "properties": {name: {"type": "array", "items": {"type": "number"}} for name in fields},
              "required": list(fields), "description": _VALUE_NOTE}
    return _schema("piezolab.InternalBlock", "True internal signals, samples k0, k0+1, ...",
                   {"k0": _K0, "dt": _DT, "values": values})


# -- numbers --------------------------------------------------------------------------
def number_literal(x: float) -> str:
    """JSON text of one sample: repr (exact round trip), null for NaN, +-1e999 for +-inf."""
    if math.isfinite(x):
        return repr(x)
    return "null" if math.isnan(x) else ("1e999" if x > 0 else "-1e999")


def _json_bytes(data: Any) -> bytes:
    return json.dumps(data, separators=(",", ":"), allow_nan=False, default=_plain).encode()


def _plain(value: Any) -> Any:
    if hasattr(value, "tolist"):  # numpy scalars and arrays in a spec
        return value.tolist()
    if hasattr(value, "model_dump"):  # pydantic models
        return value.model_dump(mode="json")
    raise TypeError(f"{type(value).__name__} is not JSON serialisable")


def split_column(name: str) -> tuple[str, str]:
    axis, dot, signal = name.partition(".")
    if not dot or not _FIELD.fullmatch(axis):
        raise ValueError(f"column {name!r}: expected '<axis>.<signal>' with an axis of letters, digits and '_'")
    if signal.startswith(PREDICTION):
        model = signal[len(PREDICTION):]
        if not _NAME.fullmatch(model) or model == BLOCK:
            raise ValueError(f"column {name!r}: a model name is letters, digits, '_', '-', '.' (and not 'block')")
    elif not _FIELD.fullmatch(signal):
        raise ValueError(f"column {name!r}: a signal name is letters, digits and '_'")
    return axis, signal


def signal_topic(axis: str, signal: str) -> str:
    """Topic of a scalar signal column; internal signals share /<axis>/internal."""
    return f"/{axis}/{SIGNAL_TOPICS.get(signal, signal)}"


class RunLog:
    """Write one run's MCAP log. Use as a context manager, or call ``close()``.

    The file must not exist yet. ``spec`` is stored as JSON in the ``run`` metadata record;
    ``t0_ns`` (Unix ns of sample 0) defaults to now. Thread-safe.
    """

    def __init__(self, path: str | os.PathLike, *, run_id: str, spec: Mapping[str, Any], fs: float,
                 t0_ns: int | None = None, per_sample: bool = True, block_samples: int = 1000,
                 flush_interval_s: float = 1.0, fsync_on_flush: bool = True, chunk_size: int = 1 << 20) -> None:
        if not (math.isfinite(fs) and fs > 0):
            raise ValueError(f"fs must be a positive number of Hz, got {fs!r}")
        if block_samples < 1:
            raise ValueError(f"block_samples must be >= 1, got {block_samples!r}")
        if not flush_interval_s > 0:
            raise ValueError(f"flush_interval_s must be > 0, got {flush_interval_s!r}")
        self.path = Path(path)
        self.run_id, self.fs = str(run_id), float(fs)
        self.t0_ns = time.time_ns() if t0_ns is None else int(t0_ns)
        self.per_sample, self.block_samples = bool(per_sample), int(block_samples)
        self.flush_interval_s, self.fsync_on_flush = float(flush_interval_s), bool(fsync_on_flush)
        self.samples_written = 0  # 1 + highest sample index written so far
        self.flushed_samples = 0  # samples_written as of the last flush
        self.closed = False
        spec_json = _json_bytes(dict(spec)).decode()
        self._lock = threading.Lock()
        self._schemas: dict[bytes, int] = {}
        self._channels: dict[str, int] = {}
        self._internal_fields: dict[str, list[str]] = {}
        self._dirty = False
        self._file = open(self.path, "xb")
        try:
            self._writer = McapFile(self._file, chunk_size=chunk_size,
                                    library=f"piezolab {software_version()} (python mcap {mcap.__version__} records)")
            self._writer.metadata("run", {
                "layout": LAYOUT, "run_id": self.run_id, "spec": spec_json, "piezolab_version": software_version(),
                "fs": repr(self.fs), "t0_ns": str(self.t0_ns)})
            self._flush()  # header and run metadata on disk before the first sample
        except BaseException:
            self._file.close()
            self.path.unlink(missing_ok=True)
            raise
        _fsync_dir(self.path.parent)
        self._stop = threading.Event()
        self._flusher = threading.Thread(target=self._flush_periodically, name=f"runlog-flush-{self.run_id}", daemon=True)
        self._flusher.start()

    # -- public API ---------------------------------------------------------------
    def write_columns(self, columns: Mapping[str, np.ndarray], start_index: int) -> None:
        """Log rows ``start_index, start_index+1, ...`` of equal-length columns ``<axis>.<signal>``.

        ``measured`` goes to /<axis>/position; ``error = reference - measured`` is added when
        both are given and ``error`` is not; signals other than command, applied, measured,
        reference, error and ``prediction/<model>`` are true internals (/<axis>/internal).
        """
        if start_index < 0:
            raise ValueError(f"start_index must be >= 0, got {start_index}")
        scalars, internals, n = self._prepare(columns)
        if n == 0:
            return
        with self._lock:
            self._check_open()
            topics = [Topic(self._channel(f"{topic}/{BLOCK}", BLOCK_SCHEMA),
                            self._channel(topic, SAMPLE_SCHEMA) if self.per_sample else None, [values])
                      for topic, values in scalars]
            topics += [Topic(self._channel(f"{topic}/{BLOCK}", internal_block_schema(fields)),
                             self._channel(topic, internal_schema(fields)) if self.per_sample else None, arrays, fields)
                       for topic, fields, arrays in internals]
        # A slice of whole blocks at a time (the same blocks as in one piece): the texts of every
        # number of a call are built before its records, 32 bytes a value, so the backend's
        # fill-in of a 3,000,000-sample run's log (backend/runs/tracking.py) took ~1 GB at once.
        step = max(1, ENCODE_ROWS // self.block_samples) * self.block_samples
        for i0 in range(0, n, step):
            i1 = min(n, i0 + step)
            self._write_rows([dataclasses.replace(topic, values=[values[i0:i1] for values in topic.values])
                              for topic in topics], start_index + i0, i1 - i0)

    def _write_rows(self, topics: list[Topic], start_index: int, n: int) -> None:
        times = sample_time_ns(self.t0_ns, np.arange(start_index, start_index + n), self.fs)
        rows_done = iter(range(start_index + self.block_samples, start_index + n + self.block_samples, self.block_samples))

        def on_block(records: bytes, index) -> None:
            with self._lock:
                self._check_open()
                self._writer.add_records(records, index)
                self.samples_written = max(self.samples_written, min(next(rows_done), start_index + n))
                self._dirty = True
                self._maybe_flush()

        encode_rows(topics, start_index, times, repr(1.0 / self.fs), self.block_samples, on_block)

    def write_prediction(self, axis: str, model: str, values: np.ndarray, start_index: int = 0) -> None:
        """Log a model's predicted output of ``axis`` on /<axis>/prediction/<model>."""
        self.write_columns({f"{axis}.{PREDICTION}{model}": values}, start_index)

    def write_event(self, state: str, reason: str | None = None, *, k: int | None = None) -> None:
        """Log a state change on /events at sample k (default: the samples written so far)."""
        with self._lock:
            self._check_open()
            k = self.samples_written if k is None else int(k)
            self._message(EVENTS_TOPIC, EVENT_SCHEMA, k, _json_bytes(
                {"k": k, "state": str(state), "reason": "" if reason is None else str(reason), "wall_time_s": time.time()}))
            self._dirty = True
            self._maybe_flush()

    def write_progress(self, done: float, total: float) -> None:
        """Log progress on /progress at the current sample."""
        with self._lock:
            self._check_open()
            k = self.samples_written
            fraction = done / total if total else 0.0
            self._message(PROGRESS_TOPIC, PROGRESS_SCHEMA, k, _json_bytes(
                {"k": k, "done": done, "total": total, "fraction": fraction, "wall_time_s": time.time()}))
            self._dirty = True
            self._maybe_flush()

    def attach_model(self, name: str, model_json: Mapping[str, Any] | str | bytes) -> None:
        """Attach a model envelope (piezolab/models/base.py) as ``model/<name>.json``."""
        if not _NAME.fullmatch(name):
            raise ValueError(f"model name {name!r}: letters, digits, '_', '-', '.' only")
        if isinstance(model_json, (str, bytes)):
            data = model_json.encode() if isinstance(model_json, str) else bytes(model_json)
            json.loads(data)  # refuse what is not JSON
        else:
            data = _json_bytes(dict(model_json))
        with self._lock:
            self._check_open()
            self._writer.attachment(create_time=time.time_ns(), log_time=self._time(self.samples_written),
                                    name=f"model/{name}.json", media_type=MODEL_MEDIA_TYPE, data=data)
            self._flush()

    def flush(self) -> None:
        """Close the current chunk, write it out and (by default) fsync it now."""
        with self._lock:
            self._check_open()
            self._flush()

    def close(self) -> None:
        """Finish the file (summary, footer), fsync it and close it. Idempotent."""
        if self.closed:
            return
        self._stop.set()
        self._flusher.join()
        with self._lock:
            if self.closed:
                return
            self.closed = True
            try:
                self._writer.finish()
                self._file.flush()
                os.fsync(self._file.fileno())
                self.flushed_samples = self.samples_written
            finally:
                self._file.close()
        _fsync_dir(self.path.parent)

    def __enter__(self) -> "RunLog":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- internals ----------------------------------------------------------------
    def _prepare(self, columns: Mapping[str, np.ndarray]):
        arrays: dict[str, dict[str, np.ndarray]] = {}
        n = None
        for name, values in columns.items():
            axis, signal = split_column(name)
            array = np.asarray(values, dtype=np.float64)
            if array.ndim != 1 or (n is not None and len(array) != n):
                raise ValueError(f"column {name!r} has shape {array.shape}, expected ({n if n is not None else 'n'},)")
            n = len(array)
            arrays.setdefault(axis, {})[signal] = array
        scalars: list[tuple[str, np.ndarray]] = []
        internals: list[tuple[str, list[str], list[np.ndarray]]] = []
        for axis, signals in arrays.items():
            if "error" not in signals and "reference" in signals and "measured" in signals:
                signals["error"] = signals["reference"] - signals["measured"]
            inner = sorted(s for s in signals if s not in SIGNAL_TOPICS and not s.startswith(PREDICTION))
            for signal in sorted(set(signals) - set(inner)):
                scalars.append((signal_topic(axis, signal), signals[signal]))
            if inner:
                known = self._internal_fields.setdefault(axis, inner)
                if known != inner:
                    raise ValueError(f"axis {axis!r}: internal signals {inner} differ from the run's {known}")
                internals.append((f"/{axis}/{INTERNAL}", inner, [signals[s] for s in inner]))
        return scalars, internals, n or 0

    def _message(self, topic: str, schema: dict[str, Any], k: int, data: bytes) -> None:
        self._writer.add_message(self._channel(topic, schema), self._time(k), data, k)

    def _channel(self, topic: str, schema: dict[str, Any]) -> int:
        channel = self._channels.get(topic)
        if channel is None:
            data = json.dumps(schema, separators=(",", ":")).encode()
            schema_id = self._schemas.get(data)
            if schema_id is None:
                schema_id = self._schemas[data] = self._writer.schema(schema["title"], "jsonschema", data)
            channel = self._channels[topic] = self._writer.channel(topic, "json", schema_id, _channel_metadata(topic))
        return channel

    def _time(self, k: int) -> int:
        return sample_time_ns(self.t0_ns, k, self.fs)

    def _check_open(self) -> None:
        if self.closed:
            raise ValueError(f"run log {self.path} is closed")

    def _maybe_flush(self) -> None:
        if self._dirty and time.monotonic() - self._last_flush >= self.flush_interval_s:
            self._flush()

    def _flush(self) -> None:
        self._writer.flush()
        if self.fsync_on_flush:
            os.fsync(self._file.fileno())
        self._last_flush = time.monotonic()
        self.flushed_samples = self.samples_written
        self._dirty = False

    def _flush_periodically(self) -> None:
        while not self._stop.wait(self.flush_interval_s / 4):
            with self._lock:
                if not self.closed:
                    self._maybe_flush()


def _channel_metadata(topic: str) -> dict[str, str]:
    parts = topic.strip("/").split("/")
    if len(parts) < 2:
        return {}
    form = BLOCK if parts[-1] == BLOCK else "sample"
    name = "/".join(parts[1:-1] if form == BLOCK else parts[1:])
    signal = TOPIC_SIGNALS.get(name, name)
    meta = {"axis": parts[0], "signal": signal, "form": form}
    if signal in UNITS or signal.startswith(PREDICTION):
        meta["unit"] = UNITS.get(signal, "um")
    return meta


def _fsync_dir(directory: Path) -> None:
    try:
        fd = os.open(directory, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)
