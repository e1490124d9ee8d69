"""Conformance: the lockstep remote loop and its watchdog (docs/stage-protocol.md §11, §13)."""

import json

import pytest

from services.bus import frames, keys
from services.bus.messages import LoopOpenReply

SIGNALS = ("command", "applied", "measured")


@pytest.fixture(autouse=True)
def remote_loop(stage):
    stage.require("remote_loop")


def _open(stage, axes, **fields):
    return LoopOpenReply.model_validate(stage.query_json(keys.STAGE_LOOP_OPEN, {"axes": axes, **fields}))


def _step_payload(stage, token, commands):
    return stage.frame({f"{axis}.command": [value] for axis, value in commands.items()}, {"loop": token})


def _step(stage, token, commands):
    """One lockstep query: u(k) in, y(k+1) out (a one-row frame with every axis's measurement)."""
    replies = stage.query(keys.STAGE_LOOP_STEP, _step_payload(stage, token, commands))
    assert len(replies) == 1, f"loop/step: expected one reply, got {len(replies)}"
    reply = replies[0]
    if not reply.ok:
        raise stage.ReplyError(reply.error())
    assert reply.key == stage.key(keys.STAGE_LOOP_STEP)
    frame = frames.decode(reply.payload)
    assert frame.header.get("loop") == token, frame.header
    assert set(frame.columns) == {f"{axis}.measured" for axis in stage.axes} and frame.n_samples == 1, frame.columns
    return {name.split(".")[0]: float(values[0]) for name, values in frame.columns.items()}


def _close(stage, token):
    return stage.stream(keys.STAGE_LOOP_CLOSE, json.dumps({"loop": token}))


def _mid(stage, axis, fraction=0.5):
    low, high = stage.input_range(axis)
    return low + fraction * (high - low)


def test_open_step_close_records_every_step_with_the_timing_convention(stage):
    axes = stage.axes
    # A generous watchdog: this test's pauses (status, close) must not be mistaken for silence.
    opened = _open(stage, axes, watchdog_ms=10_000)
    assert opened.loop and opened.axes == axes and opened.watchdog_ms == 10_000
    assert sorted(opened.measured) == sorted(axes)
    n = 200
    sent = {axis: [] for axis in axes}
    seen = {axis: [opened.measured[axis]] for axis in axes}  # y(0), y(1), …
    out_of_range = {axis: 0 for axis in axes}
    for k in range(n):
        commands = {axis: _mid(stage, axis, 0.1 + 0.6 * k / n) for axis in axes}
        if k in (50, 51, 52):  # three out-of-range commands on the first axis
            commands[axes[0]] = _mid(stage, axes[0], 1.5)
            out_of_range[axes[0]] += 1
        measured = _step(stage, opened.loop, commands)
        for axis in axes:
            sent[axis].append(commands[axis])
            seen[axis].append(measured[axis])
    assert stage.status().state == "running"
    result = _close(stage, opened.loop)
    summary = result.summary
    assert summary.n_samples == n and result.rows() == n
    assert summary.fault is None and summary.aborted is False
    assert {axis: summary.saturated[axis] for axis in axes} == out_of_range
    for axis in axes:
        low, high = stage.input_range(axis)
        for signal in SIGNALS:
            assert len(result.columns[f"{axis}.{signal}"]) == n, f"{axis}.{signal}"
        assert result.columns[f"{axis}.command"].tolist() == sent[axis], "command column: u(k) as sent"
        applied = result.columns[f"{axis}.applied"]
        assert applied.min() >= low and applied.max() <= high
        # Row k holds y(k): what the client had when it chose u(k).
        assert result.columns[f"{axis}.measured"].tolist() == seen[axis][:n], f"{axis}.measured[k] is y(k)"
    status = stage.status()
    assert status.state == "idle" and status.owner is None
    for axis in axes:
        assert status.last_applied[axis] == min(max(sent[axis][-1], stage.input_range(axis)[0]), stage.input_range(axis)[1])


def test_a_loop_on_some_axes_records_only_those_axes(stage):
    axis = stage.axes[-1]
    opened = _open(stage, [axis], watchdog_ms=5000)
    assert opened.watchdog_ms == 5000 and list(opened.measured) == [axis]
    for _ in range(5):
        _step(stage, opened.loop, {axis: _mid(stage, axis, 0.3)})
    result = _close(stage, opened.loop)
    assert result.summary.n_samples == 5
    assert {name.split(".")[0] for name in result.columns} == {axis}


def test_the_watchdog_sends_a_silent_loop_to_the_safe_state(stage, events):
    axes = stage.axes
    opened = _open(stage, axes)
    assert opened.watchdog_ms == stage.info.watchdog_ms, "watchdog_ms defaults to the stage's"
    holds = {axis: _mid(stage, axis) for axis in axes}
    for _ in range(10):
        _step(stage, opened.loop, holds)
    # ... and now the controller goes quiet.
    event = events.wait_for(lambda e: e.event == "watchdog", "'watchdog' event", timeout_s=max(10.0, stage.info.watchdog_ms / 50))
    assert event.detail
    events.wait_for(lambda e: e.event == "safe_state", "'safe_state' event")
    status = stage.wait_status(stage.at_safe_state, "every axis ramped to its safe-state command")
    assert status.state == "fault" and status.fault, status
    with pytest.raises(stage.ReplyError) as late:
        _step(stage, opened.loop, holds)
    assert late.value.reply.code == "watchdog", late.value.reply
    result = _close(stage, opened.loop)
    assert result.summary.n_samples == 10 and result.summary.fault
    expected = max(stage.ramp_samples(value) for value in holds.values())
    assert abs(result.summary.safe_ramp_samples - expected) <= 1, (result.summary.safe_ramp_samples, expected)
    assert not events.errors, events.errors


def test_a_non_finite_command_in_a_step_faults_the_loop(stage, events):
    axes = stage.axes
    opened = _open(stage, axes, watchdog_ms=10_000)
    _step(stage, opened.loop, {axis: _mid(stage, axis, 0.4) for axis in axes})
    commands = {axis: _mid(stage, axis, 0.4) for axis in axes}
    commands[axes[0]] = float("nan")
    with pytest.raises(stage.ReplyError) as faulted:
        _step(stage, opened.loop, commands)
    assert faulted.value.reply.code == "fault", faulted.value.reply
    status = stage.wait_status(stage.at_safe_state, "every axis at its safe-state command")
    assert status.state == "fault"
    events.wait_for(lambda e: e.event == "fault", "'fault' event")
    result = _close(stage, opened.loop)
    assert result.summary.n_samples == 1 and result.summary.fault, result.summary


def test_abort_ends_a_remote_loop(stage, events):
    axes = stage.axes
    opened = _open(stage, axes, watchdog_ms=10_000)
    _step(stage, opened.loop, {axis: _mid(stage, axis, 0.3) for axis in axes})
    assert stage.abort() == {"aborted": True}
    stage.wait_status(stage.at_safe_state, "every axis at its safe-state command")
    with pytest.raises(stage.ReplyError) as stopped:
        _step(stage, opened.loop, {axis: _mid(stage, axis, 0.3) for axis in axes})
    assert stopped.value.reply.code == "aborted", stopped.value.reply
    result = _close(stage, opened.loop)
    assert result.summary.aborted is True and result.summary.n_samples == 1
    events.wait_for(lambda e: e.event == "aborted", "'aborted' event")


def test_wrong_loop_tokens_and_bad_requests(stage):
    axes = stage.axes
    error = stage.expect_error(keys.STAGE_LOOP_OPEN, json.dumps({"axes": ["no_such_axis"]}), "invalid")
    assert error.field == "axes", error
    error = stage.expect_error(keys.STAGE_LOOP_OPEN, json.dumps({"axes": []}), "invalid")
    assert error.field == "axes", error
    error = stage.expect_error(keys.STAGE_LOOP_OPEN, json.dumps({"axes": axes, "watchdog_ms": 0}), "invalid")
    assert error.field == "watchdog_ms", error
    assert stage.status().owner is None, "a refused open takes no lease"
    opened = _open(stage, axes, watchdog_ms=10_000)
    try:
        error = stage.expect_error(keys.STAGE_LOOP_STEP, _step_payload(stage, "not-the-loop", {a: 1.0 for a in axes}), "not_found")
        assert error.field == "loop", error
        error = stage.expect_error(keys.STAGE_LOOP_STEP, b"not a frame", "invalid")
        assert error.field == "payload", error
        error = stage.expect_error(keys.STAGE_LOOP_STEP, _step_payload(stage, opened.loop, {axes[0]: 1.0} if len(axes) > 1 else {}),
                                   "invalid")
        assert error.field == "payload", error
        # One step is one sample (§13): a frame with two rows is refused, not played in part.
        two_rows = stage.frame({f"{axis}.command": [_mid(stage, axis, 0.2)] * 2 for axis in axes}, {"loop": opened.loop})
        error = stage.expect_error(keys.STAGE_LOOP_STEP, two_rows, "invalid")
        assert error.field == "payload", error
        error = stage.expect_error(keys.STAGE_LOOP_CLOSE, json.dumps({"loop": "not-the-loop"}), "not_found")
        assert error.field == "loop", error
        # The stage stays in use by the open loop: a wrong close freed nothing.
        assert stage.status().owner is not None, "the open loop's implicit lease survives a wrong close"
        stage.expect_error(keys.STAGE_ACQUIRE, json.dumps({"owner": "conformance-B"}), "busy")
        stage.expect_error(keys.STAGE_PLAYBACK, stage.frame({f"{axes[0]}.command": [1.0]}, {}), "busy")
        stage.expect_error(keys.STAGE_LOOP_OPEN, json.dumps({"axes": axes}), "busy")
        _step(stage, opened.loop, {axis: _mid(stage, axis, 0.2) for axis in axes})
    finally:
        result = _close(stage, opened.loop)
    assert result.summary.n_samples == 1
    stage.expect_error(keys.STAGE_LOOP_CLOSE, json.dumps({"loop": opened.loop}), "not_found")


def test_steps_in_any_valid_layout_are_applied_in_order(stage):
    # §13: other header fields may be ignored and the columns come in any order. A stage may
    # read steps of one layout faster, but a step in another layout is a step all the same.
    axes = stage.axes
    opened = _open(stage, axes, watchdog_ms=10_000)
    sent = {axis: [] for axis in axes}
    for k in range(12):
        commands = {axis: _mid(stage, axis, 0.2 + 0.05 * k) for axis in axes}
        columns = {f"{axis}.command": [value] for axis, value in commands.items()}
        if k % 3 == 1:
            columns = dict(reversed(list(columns.items())))  # the columns in the other order
        header = {"loop": opened.loop, **({"k": k} if k % 3 == 2 else {})}  # an extra header field
        if k % 4 == 3:  # §13: columns other than the loop axes' commands are ignored
            columns[f"{axes[0]}.reference"] = [1.0]
        replies = stage.query(keys.STAGE_LOOP_STEP, stage.frame(columns, header))
        assert len(replies) == 1 and replies[0].ok, replies
        frame = frames.decode(replies[0].payload)
        assert frame.header.get("loop") == opened.loop and frame.n_samples == 1
        for axis in axes:
            sent[axis].append(commands[axis])
    result = _close(stage, opened.loop)
    assert result.summary.n_samples == 12
    for axis in axes:
        assert result.columns[f"{axis}.command"].tolist() == sent[axis], axis
