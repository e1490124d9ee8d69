"""Conformance: open-loop playback, its safety rules, abort and the published topics (docs/stage-protocol.md §5, §6, §10–§12, §15)."""

import json
import struct
import threading

import numpy as np
import pytest

from services.bus import frames, keys
from services.bus.messages import Progress

BASE_SIGNALS = {"command", "applied", "measured"}
ABORT_TEST_SAMPLES = 3_000_000


def _span(stage, axis):
    low, high = stage.input_range(axis)
    return low, high, high - low


def _in_range_waveform(stage, n):
    """A slow, distinct, in-range waveform per axis."""
    t = np.arange(n) / n
    columns = {}
    for i, axis in enumerate(stage.axes):
        low, high, span = _span(stage, axis)
        columns[f"{axis}.command"] = low + span * (0.5 + 0.3 * np.sin(2 * np.pi * (t + 0.1 * i)))
    return columns


def _set_all_axes(stage, values):
    """Hold each axis at a known command with a short playback."""
    columns = {f"{axis}.command": np.full(30, values[axis]) for axis in stage.axes}
    result = stage.stream(keys.STAGE_PLAYBACK, stage.frame(columns, {"include_internal": False}))
    assert result.summary.n_samples == 30 and result.summary.fault is None
    return result


def test_playback_replies_chunk_frames_then_one_final_frame_with_the_summary(stage):
    n, chunk = 1000, 256
    waveform = _in_range_waveform(stage, n)
    result = stage.stream(keys.STAGE_PLAYBACK, stage.frame(waveform, {"chunk_samples": chunk, "include_internal": False}))
    starts = [frame.start_index for frame in result.frames if frame.n_samples]
    assert starts == list(range(0, n, chunk)), f"chunk start indices {starts}"
    assert all(frame.n_samples <= chunk for frame in result.frames)
    assert result.rows() == n and result.summary.n_samples == n
    assert result.summary.fault is None and result.summary.aborted is False
    assert result.summary.saturated == {axis: 0 for axis in stage.axes}
    expected = {f"{axis}.{signal}" for axis in stage.axes for signal in BASE_SIGNALS}
    assert set(result.columns) == expected, "include_internal=false: command, applied, measured per axis"
    for axis in stage.axes:
        low, high, span = _span(stage, axis)
        assert result.columns[f"{axis}.command"].tobytes() == waveform[f"{axis}.command"].tobytes(), "command echoes the request"
        applied = result.columns[f"{axis}.applied"]
        assert np.all(np.abs(applied - waveform[f"{axis}.command"]) <= 1e-3 * span), "in-range commands are applied as sent"
        assert np.all(np.isfinite(result.columns[f"{axis}.measured"]))


def test_playback_with_internal_signals_adds_only_named_columns(stage):
    n = 200
    result = stage.stream(keys.STAGE_PLAYBACK, stage.frame(_in_range_waveform(stage, n), {"include_internal": True}))
    extra = {"position", *stage.info.internal_signals} if stage.info.simulated else set()
    expected = {f"{axis}.{signal}" for axis in stage.axes for signal in BASE_SIGNALS | extra}
    if stage.info.simulated:
        assert set(result.columns) == expected
    else:
        assert set(result.columns) == {f"{axis}.{signal}" for axis in stage.axes for signal in BASE_SIGNALS}
    assert all(len(values) == n for values in result.columns.values())


def test_out_of_range_commands_are_clamped_and_counted(stage):
    n = 2000
    waveform, out_of_range = {}, {}
    for i, axis in enumerate(stage.axes):
        low, high, span = _span(stage, axis)
        values = np.linspace(low - (0.1 + 0.1 * i) * span, high + 0.05 * span, n)
        waveform[f"{axis}.command"] = values
        out_of_range[axis] = int(((values < low) | (values > high)).sum())
    before = stage.status().saturation_counts
    result = stage.stream(keys.STAGE_PLAYBACK, stage.frame(waveform, {"chunk_samples": 700, "include_internal": False}))
    assert result.summary.n_samples == n and result.rows() == n
    assert result.summary.saturated == out_of_range, "summary.saturated counts the clamped samples per axis"
    for axis in stage.axes:
        low, high, span = _span(stage, axis)
        command = waveform[f"{axis}.command"]
        applied = result.columns[f"{axis}.applied"]
        assert len(applied) == n and len(result.columns[f"{axis}.measured"]) == n
        assert result.columns[f"{axis}.command"].tobytes() == command.tobytes(), "command is the requested value"
        assert applied.min() >= low and applied.max() <= high, f"{axis}: applied leaves {low}..{high}"
        assert np.all(applied[command > high] >= high - 1e-3 * span), "above the range: clamped to the top"
        assert np.all(applied[command < low] <= low + 1e-3 * span), "below the range: clamped to the bottom"
    after = stage.status().saturation_counts
    assert {axis: after[axis] - before[axis] for axis in stage.axes} == out_of_range, "status counts the same samples"


@pytest.mark.parametrize("bad_value", [float("nan"), float("inf"), float("-inf")], ids=["nan", "inf", "-inf"])
def test_a_non_finite_command_faults_plays_nothing_and_goes_to_the_safe_state(stage, events, bad_value):
    axes = stage.axes
    holds = {axis: stage.input_range(axis)[0] + 0.5 * _span(stage, axis)[2] for axis in axes}
    _set_all_axes(stage, holds)
    before = stage.status()
    n = 500
    waveform = {}
    for axis in axes:
        low, high, span = _span(stage, axis)
        waveform[f"{axis}.command"] = np.full(n, high + span)  # out of range: would be counted if played
    waveform[f"{axes[-1]}.command"][n // 2] = bad_value
    result = stage.stream(keys.STAGE_PLAYBACK, stage.frame(waveform, {"include_internal": False}))
    assert result.summary.fault, "the summary names the fault"
    assert result.summary.n_samples == 0 and result.rows() == 0, "nothing of a faulty waveform is played"
    assert result.summary.saturated == {axis: 0 for axis in axes}
    expected_ramp = max(stage.ramp_samples(before.last_applied[axis]) for axis in axes)
    assert abs(result.summary.safe_ramp_samples - expected_ramp) <= 1, (
        f"ramp of {result.summary.safe_ramp_samples} samples from {before.last_applied} V; 1 V/ms gives {expected_ramp}")
    status = stage.wait_status(stage.at_safe_state, "every axis at its safe-state command")
    assert status.state == "fault" and status.fault, f"status after a fault: {status}"
    assert status.saturation_counts == before.saturation_counts, "no sample of the faulty waveform was counted"
    events.wait_for(lambda e: e.event == "fault", "'fault' event")
    events.wait_for(lambda e: e.event == "safe_state", "'safe_state' event")
    assert not events.errors, events.errors


def test_a_playback_longer_than_max_samples_is_invalid_and_names_n_samples(stage):
    axis = stage.axes[0]
    low, high, span = _span(stage, axis)
    before = stage.status()
    n = stage.info.max_samples + 1  # (max_samples + 1) × 8 bytes on the wire
    payload = stage.frame({f"{axis}.command": np.full(n, high + span)}, {"include_internal": False})
    error = stage.expect_error(keys.STAGE_PLAYBACK, payload, "invalid")
    del payload
    assert error.field == "n_samples", error
    assert error.limit == stage.info.max_samples, error
    after = stage.status()
    assert after.state == "idle" and after.saturation_counts == before.saturation_counts
    assert after.last_applied == before.last_applied, "nothing was played"


def _fixed(magic=frames.MAGIC, version=frames.VERSION, n_columns=1, n_samples=3, header=b'{"columns":["x.command"]}', start=0):
    padding = (-(24 + len(header))) % 8
    return struct.pack("<4sHHIIQ", magic, version, n_columns, n_samples, len(header), start) + header + b"\0" * padding


def _bad_payloads(axis):
    good = frames.encode({f"{axis}.command": np.array([1.0, 2.0, 3.0])}, header={})
    column = json.dumps({"columns": [f"{axis}.command"]}).encode()
    data = np.array([1.0, 2.0, 3.0]).tobytes()
    return {
        "not-a-frame": (b"hello, stage", "payload"),
        "json-body": (json.dumps({"chunk_samples": 10}).encode(), "payload"),
        "bad-magic": (b"XXXX" + good[4:], "payload"),
        "unsupported-version": (_fixed(version=2, header=column) + data, "payload"),
        "truncated": (good[:-8], "payload"),
        "trailing-bytes": (good + b"\0" * 8, "payload"),
        "shorter-than-fixed-header": (good[:20], "payload"),
        "header-not-json": (_fixed(header=b"{columns:" + b" " * 7) + data, "payload"),
        "header-not-an-object": (_fixed(n_columns=0, n_samples=0, header=b'["columns"]'), "payload"),
        "duplicate-column-names": (_fixed(n_columns=2, header=json.dumps({"columns": [f"{axis}.command"] * 2}).encode())
                                   + data + data, "payload"),
        "column-count-mismatch": (_fixed(n_columns=2, n_samples=3, header=column) + data + data, "payload"),
        "no-samples": (frames.encode({f"{axis}.command": np.array([])}, header={}), "n_samples"),
        "unknown-axis": (frames.encode({"no_such_axis.command": np.ones(3)}, header={}), "columns"),
        "wrong-signal": (frames.encode({f"{axis}.reference": np.ones(3)}, header={}), "columns"),
        "unknown-header-field": (frames.encode({f"{axis}.command": np.ones(3)}, header={"speed": 3}), "speed"),
        "chunk-samples-zero": (frames.encode({f"{axis}.command": np.ones(3)}, header={"chunk_samples": 0}), "chunk_samples"),
        "lease-not-a-string": (frames.encode({f"{axis}.command": np.ones(3)}, header={"lease": 5}), "lease"),
    }


@pytest.mark.parametrize("case", list(_bad_payloads("x")))
def test_a_bad_playback_request_is_invalid_and_names_the_field(stage, case):
    payload, field = _bad_payloads(stage.axes[0])[case]
    before = stage.status()
    error = stage.expect_error(keys.STAGE_PLAYBACK, payload, "invalid")
    assert error.field == field, f"{case}: field {error.field!r}, expected {field!r} ({error.message})"
    if case == "chunk-samples-zero":
        assert error.limit == 1, error
    after = stage.status()
    assert after.state == "idle" and after.owner is None and after.saturation_counts == before.saturation_counts


def test_a_playback_without_a_payload_is_invalid(stage):
    error = stage.expect_error(keys.STAGE_PLAYBACK, None, "invalid")
    assert error.field == "payload", error


def test_axes_left_out_of_a_playback_hold_their_last_command(stage):
    axes = stage.axes
    holds = {axis: stage.input_range(axis)[0] + (0.2 + 0.1 * i) * _span(stage, axis)[2] for i, axis in enumerate(axes)}
    _set_all_axes(stage, holds)
    first = axes[0]
    low, high, span = _span(stage, first)
    result = stage.stream(keys.STAGE_PLAYBACK, stage.frame({f"{first}.command": np.full(50, low + 0.7 * span)},
                                                           {"include_internal": False}))
    assert result.summary.n_samples == 50
    assert set(result.columns) == {f"{axis}.{signal}" for axis in axes for signal in BASE_SIGNALS}, "every axis is recorded"
    status = stage.status()
    for axis in axes[1:]:
        assert np.all(result.columns[f"{axis}.command"] == holds[axis]), f"{axis}: held command"
        assert np.all(np.abs(result.columns[f"{axis}.applied"] - holds[axis]) <= 1e-3 * _span(stage, axis)[2])
        assert status.last_applied[axis] == holds[axis]
    assert status.last_applied[first] == low + 0.7 * span


def test_abort_stops_a_long_playback_which_reports_it_and_goes_safe(stage, events):
    first = stage.axes[0]
    low, high, span = _span(stage, first)
    n = min(ABORT_TEST_SAMPLES, stage.info.max_samples)
    waveform = {f"{axis}.command": np.full(n, low + 0.5 * span) for axis in stage.axes}
    waveform[f"{first}.command"] = np.full(n, high + 0.2 * span)  # every played sample of this axis saturates
    payload = stage.frame(waveform, {"include_internal": False})
    del waveform
    before = stage.status()
    outcome = {}

    def play():
        try:
            outcome["result"] = stage.stream(keys.STAGE_PLAYBACK, payload, timeout_s=60 + n / 10_000)
        except BaseException as error:  # reported below
            outcome["error"] = error

    with stage.subscribe(keys.STAGE_PROGRESS, Progress.model_validate_json) as progress:
        player = threading.Thread(target=play, daemon=True)
        player.start()
        progress.wait_for(lambda p: p.operation == "playback" and p.done > 0, "playback progress", timeout_s=60)
        running = stage.status()
        assert running.state == "running" and running.operation == "playback", running
        assert running.owner is not None, "an operation without a lease runs under an implicit one"
        # Meanwhile the stage is exclusive: another client's playback is refused.
        other = stage.frame({f"{first}.command": np.ones(3)}, {})
        stage.expect_error(keys.STAGE_PLAYBACK, other, "busy")
        stage.expect_error(keys.STAGE_ACQUIRE, json.dumps({"owner": "conformance-B"}), "busy")
        assert stage.abort() == {"aborted": True}
        player.join(timeout=120)
    assert not player.is_alive(), "the playback reply never finished after abort"
    if "error" in outcome:
        raise outcome["error"]
    result = outcome["result"]
    summary = result.summary
    assert summary.aborted is True and summary.fault is None
    assert 0 < summary.n_samples < n, f"{summary.n_samples} of {n} samples played"
    assert result.rows() == summary.n_samples
    assert summary.saturated[first] == summary.n_samples
    expected_ramp = stage.ramp_samples(high)
    assert abs(summary.safe_ramp_samples - expected_ramp) <= 1, (summary.safe_ramp_samples, expected_ramp)
    status = stage.wait_status(stage.at_safe_state, "every axis at its safe-state command")
    assert status.state == "idle", "an abort is not a fault"
    assert status.saturation_counts[first] - before.saturation_counts[first] == summary.n_samples, (
        "status counts only the samples actually played")
    events.wait_for(lambda e: e.event == "aborted", "'aborted' event")
    # §15: an aborted operation finishes "ok" (not a fault; the aborted event says what happened).
    events.wait_for(lambda e: e.event == "operation_finished" and e.detail == "playback: ok",
                    "'operation_finished' with detail 'playback: ok' after the abort")
    events.wait_for(lambda e: e.event == "safe_state", "'safe_state' event")


def test_telemetry_progress_and_events_are_published(stage, events):
    n, chunk = 150_000, 65_536  # chunks of 65536, 65536 and 18928 samples
    waveform = _in_range_waveform(stage, n)
    with stage.subscribe(keys.STAGE_TELEMETRY, frames.decode) as telemetry, \
            stage.subscribe(keys.STAGE_PROGRESS, Progress.model_validate_json) as progress:
        result = stage.stream(keys.STAGE_PLAYBACK, stage.frame(waveform, {"chunk_samples": chunk, "include_internal": False}))
        progress.wait_for(lambda p: p.done == n, "progress reaching the total")
        last = telemetry.wait_for(lambda f: f.start_index + f.n_samples * f.header.get("decimation", 1) >= n,
                                  "telemetry of the last chunk")
    assert not telemetry.errors and not progress.errors, (telemetry.errors, progress.errors)
    assert last is not None
    for frame in telemetry.items:
        decimation = frame.header.get("decimation")
        assert isinstance(decimation, int) and decimation >= 1, frame.header
        assert 0 < frame.n_samples <= 1000, f"telemetry frame of {frame.n_samples} rows"
        assert frame.header.get("operation") == "playback", frame.header
        assert {f"{axis}.measured" for axis in stage.axes} <= set(frame.columns)
        rows = frame.start_index + decimation * np.arange(frame.n_samples)
        assert rows[-1] < n
        if "rows" in frame.header:  # optional (§15): the rows covered, before decimation
            covered = frame.header["rows"]
            assert (frame.n_samples - 1) * decimation < covered <= frame.n_samples * decimation, frame.header
            assert frame.start_index + covered <= n, frame.header
        for name, values in frame.columns.items():
            assert name in result.columns, f"telemetry column {name!r} is not in the reply"
            assert values.tobytes() == result.columns[name][rows].tobytes(), f"telemetry {name} row i is sample start + i·decimation"
    done = [p.done for p in progress.items if p.operation == "playback"]
    assert done == sorted(done) and all(p.total == n for p in progress.items if p.operation == "playback")
    started = [i for i, e in enumerate(events.items) if e.event == "operation_started"]
    finished = events.wait_for(lambda e: e.event == "operation_finished", "'operation_finished' event")
    assert started and started[0] < events.items.index(finished)
    assert not events.errors, events.errors


def test_the_output_at_instant_k_never_depends_on_the_command_at_k(stage):
    stage.require_simulated("changing u(k) leaves y(k) bit for bit unchanged")
    n = 400
    rng = np.random.default_rng(7)
    waveform = {}
    for axis in stage.axes:
        low, high, span = _span(stage, axis)
        waveform[f"{axis}.command"] = low + span * rng.uniform(0.1, 0.9, n)
    changed = {name: values.copy() for name, values in waveform.items()}
    for name, values in changed.items():
        low, high = stage.input_range(name.split(".")[0])
        values[-1] = low + 0.05 * (high - low) if values[-1] > (low + high) / 2 else low + 0.95 * (high - low)
    header = {"reset": True, "include_internal": True}
    a = stage.stream(keys.STAGE_PLAYBACK, stage.frame(waveform, header))
    b = stage.stream(keys.STAGE_PLAYBACK, stage.frame(changed, header))
    again = stage.stream(keys.STAGE_PLAYBACK, stage.frame(waveform, header))
    for name in a.columns:
        assert again.columns[name].tobytes() == a.columns[name].tobytes(), f"reset=true replays {name} bit for bit"
        signal = name.split(".", 1)[1]
        if signal in ("command", "applied"):
            assert a.columns[name][:-1].tobytes() == b.columns[name][:-1].tobytes()
            assert a.columns[name][-1] != b.columns[name][-1], f"{name}: the last command was changed"
        else:
            assert a.columns[name].tobytes() == b.columns[name].tobytes(), f"{name} at instant k moved with u(k)"


def test_playback_with_a_bogus_lease_is_refused(stage):
    payload = stage.frame({f"{stage.axes[0]}.command": np.ones(3)}, {"lease": "not-a-lease"})
    error = stage.expect_error(keys.STAGE_PLAYBACK, payload, "lease")
    assert error.field == "lease", error

