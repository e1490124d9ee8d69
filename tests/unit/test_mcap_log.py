"""Run logs as MCAP (runlog, docs/mcap-layout.md): round trip, plain-reader view,
timing, flushing and recovery of a writer killed mid-run."""

import importlib.metadata
import inspect
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings, strategies as st
from hypothesis.extra.numpy import arrays
from mcap.reader import make_reader

from piezolab.models import LTIModel, model_from_json
from runlog import LAYOUT, RunLog, read_run, recover, sample_time_ns
from runlog.read import RunLogError

REPO = Path(__file__).resolve().parents[2]
FS = 30_000.0
T0 = 1_700_000_000_000_000_000


def run_columns(n: int, k0: int = 0, axes: str = "xy", internal: bool = True) -> dict[str, np.ndarray]:
    """Deterministic stand-in for a stage record (the killed-writer child computes the same)."""
    k = np.arange(k0, k0 + n, dtype=np.float64)
    columns = {}
    for i, axis in enumerate(axes):
        columns[f"{axis}.command"] = np.sin(k * 1e-3 + i) * 7.5
        columns[f"{axis}.applied"] = np.round(columns[f"{axis}.command"] * 4096) / 4096
        columns[f"{axis}.measured"] = np.cos(k * 7e-4 + i) / 3 + k * 1e-9
        columns[f"{axis}.reference"] = np.sin(k * 7e-4 + i) / 3
        if internal:
            columns[f"{axis}.position"] = np.cos(k * 7e-4 + i) / 3
            for j, name in enumerate(("w1", "w2", "h")):
                columns[f"{axis}.{name}"] = np.sin(k * 1e-4 * (j + 1)) ** 3
    return columns


def plain_messages(path):
    with open(path, "rb") as f:
        reader = make_reader(f)
        return [(channel.topic, message, json.loads(message.data))
                for _, channel, message in reader.iter_messages(log_time_order=False)]


def bits(values) -> bytes:
    return np.asarray(values, dtype="<f8").tobytes()


# -- round trip ---------------------------------------------------------------------------
def test_columns_round_trip_bit_exact_with_error_prediction_and_internals(tmp_path):
    path = tmp_path / "run.mcap"
    columns = run_columns(2500)
    with RunLog(path, run_id="r1", spec={"kind": "tracking"}, fs=FS, t0_ns=T0, block_samples=700) as log:
        log.write_columns({name: values[:1200] for name, values in columns.items()}, 0)
        log.write_columns({name: values[1200:] for name, values in columns.items()}, 1200)
        log.write_prediction("x", "lti", columns["x.command"] * 0.5)
    data = read_run(path)
    assert data.complete and data.notes == []
    for name, values in columns.items():
        assert bits(data.columns[name]) == bits(values), name
    for axis in "xy":  # bookkeeping: error = reference - measured, bit for bit
        expected = columns[f"{axis}.reference"] - columns[f"{axis}.measured"]
        assert bits(data.columns[f"{axis}.error"]) == bits(expected)
    assert bits(data.columns["x.prediction/lti"]) == bits(columns["x.command"] * 0.5)
    topics = {topic for topic, _, _ in plain_messages(path)}
    for axis in "xy":
        for name in ("command", "applied", "position", "reference", "error", "internal"):
            assert {f"/{axis}/{name}", f"/{axis}/{name}/block"} <= topics
    assert {"/x/prediction/lti", "/x/prediction/lti/block"} <= topics
    internal = next(m for topic, _, m in plain_messages(path) if topic == "/x/internal")
    assert set(internal) == {"k", "position", "w1", "w2", "h"}


def test_a_long_write_is_encoded_in_slices_of_whole_blocks_with_the_same_messages(tmp_path, monkeypatch):
    """A write longer than ENCODE_ROWS (a log's fill-in: millions of rows) is encoded a slice at a
    time, the slices whole blocks: the same messages, the same values, as one piece."""
    from runlog import mcap_log

    columns = run_columns(1000, k0=30, axes="x")
    logs, encoded = {}, []
    encode_rows = mcap_log.encode_rows
    monkeypatch.setattr(mcap_log, "encode_rows", lambda topics, k0, times, *rest: (
        encoded.append(len(times)), encode_rows(topics, k0, times, *rest)))
    for name, rows in (("whole", 10**6), ("sliced", 100)):
        monkeypatch.setattr(mcap_log, "ENCODE_ROWS", rows)
        logs[name] = tmp_path / f"{name}.mcap"
        with RunLog(logs[name], run_id="s", spec={}, fs=FS, t0_ns=T0, block_samples=70) as log:
            log.write_columns(columns, 30)
            assert log.samples_written == 1030
    assert encoded == [1000] + [70] * 14 + [20]  # 100 rows a slice, rounded down to whole blocks of 70
    whole, sliced = read_run(logs["whole"]), read_run(logs["sliced"])
    for name, values in whole.columns.items():
        assert bits(sliced.columns[name]) == bits(values), name
    messages = {name: [(topic, message.log_time, body) for topic, message, body in plain_messages(path)]
                for name, path in logs.items()}  # blocks and per-sample messages
    assert messages["sliced"] == messages["whole"]
    assert len([m for m in messages["whole"] if m[0].endswith("/block")]) == 15 * 6  # 15 blocks of 6 topics


special = st.sampled_from([0.0, -0.0, 5e-324, -2.2250738585072014e-308, 1.7976931348623157e308,
                           0.1, 1 / 3, float("inf"), float("-inf"), float("nan")])


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(arrays(np.float64, st.integers(1, 60), elements=st.one_of(st.floats(), special)), st.integers(0, 10**6))
def test_any_float_survives_json_exactly(tmp_path, values, start):
    """Python's json (repr) round-trips every finite float bit for bit; NaN -> null -> NaN, +-inf -> +-1e999."""
    path = tmp_path / f"f{time.monotonic_ns()}.mcap"
    with RunLog(path, run_id="f", spec={}, fs=FS, t0_ns=0, block_samples=7) as log:
        log.write_columns({"x.command": values}, start)
    got = read_run(path).columns["x.command"]
    assert np.isnan(got[:start]).all() and len(got) == start + len(values)
    got = got[start:]
    finite = np.isfinite(values)
    assert bits(got[finite]) == bits(values[finite])
    assert np.array_equal(np.isnan(got), np.isnan(values))
    assert np.array_equal(got[np.isinf(values)], values[np.isinf(values)])
    # The per-sample messages carry the same values (what Foxglove plots).
    samples = {m["k"]: m["value"] for topic, _, m in plain_messages(path) if topic == "/x/command"}
    decoded = np.array([np.nan if samples[k] is None else samples[k] for k in range(start, start + len(values))])
    assert bits(decoded[finite]) == bits(values[finite])


# -- what a plain MCAP reader (and Foxglove) sees --------------------------------------
FOXGLOVE_SCALARS = {"number", "integer", "string", "boolean"}


def check_foxglove_schema(schema: dict) -> None:
    """The subset of JSON Schema that Foxglove's parseJsonSchema accepts: one type per field."""
    assert schema["type"] == "object" and isinstance(schema["properties"], dict)
    for name, field in schema["properties"].items():
        kind = field["type"]
        assert isinstance(kind, str), name
        if kind == "object":
            check_foxglove_schema(field)
        elif kind == "array":
            assert field["items"]["type"] in FOXGLOVE_SCALARS, name
        else:
            assert kind in FOXGLOVE_SCALARS, name


def check_message(schema: dict, message) -> None:
    kind = schema["type"]
    if kind == "object":
        assert set(message) == set(schema["properties"]) == set(schema["required"])
        for name, field in schema["properties"].items():
            check_message(field, message[name])
    elif kind == "array":
        for item in message:
            check_message(schema["items"], item)
    elif kind == "number":
        assert message is None or isinstance(message, (int, float))  # null: a NaN sample
    elif kind == "integer":
        assert isinstance(message, int) and not isinstance(message, bool)
    elif kind == "string":
        assert isinstance(message, str)


def test_plain_mcap_reader_sees_schemas_metadata_and_attachments(tmp_path):
    path = tmp_path / "run.mcap"
    spec = {"kind": "identification", "signal": {"type": "multisine", "amplitude_v": 2.5}, "axes": ["x", "y"]}
    model = LTIModel(b=(0.0, 0.245, 0.1), a=(1.0, -0.6, -0.084), fitted_on={"run": "r7"})
    with RunLog(path, run_id="r7", spec=spec, fs=FS, t0_ns=T0) as log:
        log.write_event("running", "started by test")
        log.write_columns(run_columns(1500), 0)
        log.write_progress(1500, 1500)
        log.attach_model("lti", model.to_json())
        log.write_event("succeeded")
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        metadata = {record.name: record.metadata for record in reader.iter_metadata()}
        attachments = list(reader.iter_attachments())
    assert summary.statistics.chunk_count >= 1 and summary.statistics.message_count > 0
    schemas = summary.schemas
    for channel in summary.channels.values():
        assert channel.message_encoding == "json", channel.topic
        assert channel.schema_id in schemas, channel.topic
        schema = schemas[channel.schema_id]
        assert schema.encoding == "jsonschema"
        check_foxglove_schema(json.loads(schema.data))
    with open(path, "rb") as f:
        for schema, channel, message in make_reader(f).iter_messages():
            check_message(json.loads(schema.data), json.loads(message.data))
    run = metadata["run"]
    assert run["layout"] == LAYOUT and run["run_id"] == "r7" and json.loads(run["spec"]) == spec
    assert run["piezolab_version"] == importlib.metadata.version("piezolab")
    assert float(run["fs"]) == FS and int(run["t0_ns"]) == T0
    (attachment,) = attachments
    assert attachment.name == "model/lti.json" and attachment.media_type == "application/json"
    assert json.loads(attachment.data) == model.to_json()
    data = read_run(path)  # and our reader says the same
    assert data.run_id == "r7" and data.spec == spec and data.fs == FS and data.t0_ns == T0
    rebuilt = model_from_json(data.models()["lti"])
    assert (rebuilt.b, rebuilt.a) == (model.b, model.a)


def test_log_times_are_sample_times(tmp_path):
    path = tmp_path / "run.mcap"
    fs = 29_999.7  # not a divisor of 1e9: times are rounded, never accumulated
    with RunLog(path, run_id="t", spec={}, fs=fs, t0_ns=T0, block_samples=250) as log:
        log.write_columns(run_columns(1000, axes="x", internal=False), 0)
        log.write_event("succeeded")
    messages = plain_messages(path)
    file_order = [m.log_time for _, m, _ in messages]
    assert file_order == sorted(file_order)  # one writing pass: the file is in time order
    for topic in ("/x/position", "/x/error"):
        samples = [(m, body) for t, m, body in messages if t == topic]
        assert [body["k"] for _, body in samples] == list(range(1000))
        times = np.array([m.log_time for m, _ in samples])
        assert times.tolist() == [T0 + round(k * 1e9 / fs) for k in range(1000)]
        assert (np.diff(times) > 0).all() and all(m.publish_time == m.log_time for m, _ in samples)
        assert abs((times[-1] - T0) * 1e-9 - 999 / fs) < 1e-9
    blocks = [(m, body) for t, m, body in messages if t == "/x/position/block"]
    assert [body["k0"] for _, body in blocks] == [0, 250, 500, 750]
    assert all(m.log_time == T0 + round(b["k0"] * 1e9 / fs) and b["dt"] == 1 / fs for m, b in blocks)
    event = next(m for t, m, _ in messages if t == "/events")
    assert event.log_time == sample_time_ns(T0, 1000, fs)


def test_events_and_progress(tmp_path):
    path = tmp_path / "run.mcap"
    with RunLog(path, run_id="e", spec={}, fs=FS, t0_ns=T0, per_sample=False) as log:
        log.write_event("running", "lease acquired")
        for i in range(4):
            log.write_columns(run_columns(100, k0=100 * i, axes="x", internal=False), 100 * i)
            log.write_progress(100 * (i + 1), 400)
        log.write_event("aborted", "user pressed stop")
    data = read_run(path)
    assert [(e["state"], e["reason"], e["k"]) for e in data.events] == [
        ("running", "lease acquired", 0), ("aborted", "user pressed stop", 400)]
    assert [(p["done"], p["total"], p["fraction"], p["k"]) for p in data.progress] == [
        (100 * i, 400, i / 4, 100 * i) for i in range(1, 5)]
    assert data.events[0]["wall_time_s"] <= data.progress[0]["wall_time_s"] <= data.events[1]["wall_time_s"]
    topics = {topic for topic, _, _ in plain_messages(path)}
    assert "/x/position" not in topics and "/x/position/block" in topics  # per_sample=False: blocks only


def test_refusals(tmp_path):
    path = tmp_path / "run.mcap"
    with RunLog(path, run_id="x", spec={}, fs=FS) as log:
        with pytest.raises(ValueError, match="x.measured"):
            log.write_columns({"x.command": np.zeros(3), "x.measured": np.zeros(2)}, 0)
        with pytest.raises(ValueError, match="axis"):
            log.write_columns({"command": np.zeros(3)}, 0)
        with pytest.raises(ValueError, match="model name"):
            log.write_prediction("x", "a/b", np.zeros(3))
        log.write_columns({"x.w1": np.zeros(2), "x.h": np.zeros(2)}, 0)
        with pytest.raises(ValueError, match="internal signals"):
            log.write_columns({"x.w1": np.zeros(2)}, 2)
    with pytest.raises(ValueError, match="closed"):
        log.write_event("late")
    with pytest.raises(FileExistsError):  # a run log is never overwritten
        RunLog(path, run_id="x", spec={}, fs=FS)
    with pytest.raises(ValueError, match="fs"):
        RunLog(tmp_path / "b.mcap", run_id="x", spec={}, fs=0.0)
    path.write_bytes(b"not an mcap file at all")
    with pytest.raises(RunLogError, match="magic"):
        recover(path)


# -- flushing and recovery ---------------------------------------------------------------
def test_a_flush_closes_the_chunk_and_the_periodic_flusher_runs_when_idle(tmp_path):
    path, copy = tmp_path / "run.mcap", tmp_path / "crash.mcap"
    columns = run_columns(3000, axes="x")
    log = RunLog(path, run_id="f", spec={}, fs=FS, t0_ns=T0, flush_interval_s=1.0)
    try:
        log.write_columns({n: v[:1000] for n, v in columns.items()}, 0)
        log.flush()
        assert log.flushed_samples == 1000
        log.write_columns({n: v[1000:2000] for n, v in columns.items()}, 1000)  # still in the open chunk
        copy.write_bytes(path.read_bytes())  # what a crash would leave now
        crashed = recover(copy)
        assert not crashed.complete and len(crashed.columns["x.measured"]) == 1000
        deadline = time.monotonic() + 5
        while log.flushed_samples < 2000 and time.monotonic() < deadline:
            time.sleep(0.02)  # no writes: the background flusher must close the chunk
        assert log.flushed_samples == 2000
        copy.write_bytes(path.read_bytes())
        crashed = recover(copy)
        for name, values in columns.items():
            assert bits(crashed.columns[name]) == bits(values[:2000]), name
        assert read_run(copy).complete is False  # read_run falls back to recovery
    finally:
        log.close()
    assert read_run(path).complete


def test_recovery_of_a_file_cut_at_any_byte(tmp_path):
    path = tmp_path / "run.mcap"
    columns = run_columns(1200, axes="x")
    with RunLog(path, run_id="cut", spec={"a": 1}, fs=FS, t0_ns=T0, block_samples=100, chunk_size=8192) as log:
        log.write_event("running")
        for k0 in range(0, 1200, 100):
            log.write_columns({n: v[k0:k0 + 100] for n, v in columns.items()}, k0)
        log.attach_model("m", {"schema": "piezolab.model/1", "type": "lti", "params": {"b": [1.0], "a": [1.0]}})
    whole = path.read_bytes()
    cut_path = tmp_path / "cut.mcap"
    rng = np.random.default_rng(3)
    cuts = sorted(set(rng.integers(0, len(whole), 120).tolist()) | {0, 5, 8, 9, 40, len(whole) - 1})
    previous = 0
    for cut in cuts:
        cut_path.write_bytes(whole[:cut])
        data = recover(cut_path)  # never raises on a torn tail
        assert not data.complete and data.notes
        lengths = {name: len(values) for name, values in data.columns.items()}
        for name, values in data.columns.items():
            assert bits(values) == bits(columns.get(name, columns["x.reference"] - columns["x.measured"])[:len(values)])
        total = sum(lengths.values())
        assert total >= previous  # a longer prefix never recovers less
        previous = total
    assert previous > 0.9 * 1200 * len(columns)


CHILD = r"""
import sys, time
import numpy as np
sys.path.insert(0, sys.argv[2])
from runlog import RunLog
""" + inspect.getsource(run_columns) + r"""

log = RunLog(sys.argv[1], run_id="killed", spec={"kind": "playback"}, fs=30000.0, t0_ns=0, flush_interval_s=0.1,
             chunk_size=4096)  # small chunks: the kill usually lands in a half-written one
log.write_event("running", "started")
k = 0
while True:
    log.write_columns(run_columns(300, k0=k), k)
    k += 300
    print(log.flushed_samples, flush=True)
    time.sleep(0.002)
"""


def test_writer_killed_mid_run_loses_nothing_it_flushed(tmp_path):
    path = tmp_path / "killed.mcap"
    child = subprocess.Popen([sys.executable, "-c", CHILD, str(path), str(REPO)], cwd=REPO,
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    flushed, flushes = 0, set()
    try:
        deadline = time.monotonic() + 30
        while len(flushes) < 5 and time.monotonic() < deadline:
            line = child.stdout.readline()
            if not line:
                pytest.fail(f"writer child ended early: {child.stderr.read()}")
            flushed = int(line)
            flushes.add(flushed)
        assert len(flushes) >= 5, "the child never flushed"
        time.sleep(np.random.default_rng().uniform(0.0, 0.25))  # land anywhere in the writing cycle
    finally:
        os.kill(child.pid, signal.SIGKILL)
        child.wait(timeout=10)
    assert child.returncode == -signal.SIGKILL
    flushed = max([flushed, *map(int, child.stdout.read().split())])  # lines printed before the kill count too
    child.stdout.close()
    child.stderr.close()
    data = read_run(path)
    assert not data.complete and data.notes, data.notes
    assert data.run_id == "killed" and data.spec == {"kind": "playback"}
    assert data.events[0]["state"] == "running"
    assert flushed > 0
    # Columns may run to different lengths (a chunk can end between two topics' blocks).
    expected = run_columns(max(len(values) for values in data.columns.values()))
    for name, values in expected.items():
        recovered = data.columns[name]
        assert len(recovered) >= flushed, name
        assert bits(recovered) == bits(values[:len(recovered)]), name


def test_a_finished_file_with_a_bad_chunk_is_refused_by_read_run_and_cut_short_by_recover(tmp_path):
    path = tmp_path / "run.mcap"
    columns = run_columns(2000, axes="x", internal=False)
    with RunLog(path, run_id="bad", spec={}, fs=FS, t0_ns=T0, chunk_size=4096, per_sample=False) as log:
        log.write_columns(columns, 0)
    whole = bytearray(path.read_bytes())
    with open(path, "rb") as f:
        chunks = sorted(make_reader(f).get_summary().chunk_indexes, key=lambda c: c.chunk_start_offset)
    middle = chunks[len(chunks) // 2]
    whole[middle.chunk_start_offset + middle.chunk_length - 10] ^= 0xFF  # inside the compressed data
    path.write_bytes(bytes(whole))
    with pytest.raises(RunLogError, match="does not check out"):
        read_run(path)
    data = recover(path)
    assert not data.complete and "does not check out" in data.notes[0]
    n = len(data.columns["x.measured"])
    assert 0 < n < 2000 and bits(data.columns["x.measured"]) == bits(columns["x.measured"][:n])
