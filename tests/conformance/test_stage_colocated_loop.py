"""Conformance: the co-located closed loop, and its equality with the remote loop (docs/stage-protocol.md §14, §15)."""

import json

import numpy as np
import pytest

from piezolab.control import PID
from services.bus import frames, keys


@pytest.fixture(autouse=True)
def colocated_loop(stage):
    stage.require("colocated_loop")


def _pid(stage, axis):
    low, high = stage.input_range(axis)
    return PID(kp=0.05, ki=0.02, kd=0.0, bias=0.0, u_min=low, u_max=high)


def _references(stage, n):
    t = np.arange(n)
    references = {}
    for i, axis in enumerate(stage.info.axes):
        low, high = axis.output_range
        references[axis.name] = low + (high - low) * (0.3 + 0.1 * i + 0.05 * np.sin(2 * np.pi * t / 600))
    return references


def _run(stage, references, *, reset=False, include_internal=False, chunk_samples=65536, telemetry_block=30):
    header = {
        "controllers": {axis: _pid(stage, axis).to_json() for axis in references},
        "reset": reset, "include_internal": include_internal, "chunk_samples": chunk_samples,
        "telemetry_block": telemetry_block,
    }
    columns = {f"{axis}.reference": values for axis, values in references.items()}
    return stage.stream(keys.STAGE_LOOP_RUN, stage.frame(columns, header))


def test_a_colocated_pid_loop_streams_its_record_and_telemetry(stage):
    n, chunk = 3000, 1000
    references = _references(stage, n)
    with stage.subscribe(keys.STAGE_TELEMETRY, frames.decode) as telemetry:
        result = _run(stage, references, chunk_samples=chunk, telemetry_block=30)
        last = telemetry.wait_for(lambda f: f.start_index + f.n_samples * f.header.get("decimation", 1) >= n,
                                  "telemetry of the last block")
    assert last is not None and not telemetry.errors, telemetry.errors
    assert [f.start_index for f in result.frames if f.n_samples] == [0, 1000, 2000]
    summary = result.summary
    assert summary.n_samples == n and result.rows() == n and summary.fault is None and not summary.aborted
    for axis, reference in references.items():
        low, high = stage.input_range(axis)
        for signal in ("reference", "command", "applied", "measured"):
            assert len(result.columns[f"{axis}.{signal}"]) == n, f"{axis}.{signal}"
        assert result.columns[f"{axis}.reference"].tobytes() == reference.tobytes(), "reference echoes the request"
        applied = result.columns[f"{axis}.applied"]
        assert applied.min() >= low and applied.max() <= high
        # u(k) = controller(y(k), r(k)): replaying the record through the same controller gives the commands.
        pid = _pid(stage, axis)
        measured = result.columns[f"{axis}.measured"]
        replayed = np.array([pid.step(float(y), float(r)) for y, r in zip(measured, reference)])
        assert replayed.tobytes() == result.columns[f"{axis}.command"].tobytes(), f"{axis}: u(k) is the PID of y(k), r(k)"
    # §15: a frame is one block of 30 rows, or consecutive whole blocks a stage faster than
    # real time publishes together, decimated by D = ⌈M / 1000⌉.
    for frame in telemetry.items:
        decimation = frame.header.get("decimation")
        assert frame.header.get("operation") == "loop/run" and isinstance(decimation, int) and decimation >= 1
        assert frame.start_index % 30 == 0 and 0 < frame.n_samples <= 1000, (frame.start_index, frame.n_samples)
        rows = frame.start_index + decimation * np.arange(frame.n_samples)
        if "rows" in frame.header:  # optional: the whole blocks covered, before decimation
            covered = frame.header["rows"]
            assert covered % 30 == 0 and (frame.n_samples - 1) * decimation < covered <= frame.n_samples * decimation
            assert frame.start_index + covered <= n, frame.header
        for name, values in frame.columns.items():
            assert values.tobytes() == result.columns[name][rows].tobytes(), name
    assert stage.status().state == "idle"


def test_bad_controllers_and_references_are_invalid(stage):
    axis = stage.axes[0]
    reference = {f"{axis}.reference": np.ones(10)}
    cases = [
        ({axis: {"type": "no-such-controller"}}, reference, f"controllers.{axis}"),
        ({axis: {"kp": 1.0}}, reference, f"controllers.{axis}"),
        ({axis: {"type": "pid", "kp": 1.0, "gain": 2.0}}, reference, f"controllers.{axis}"),
        ({}, reference, "controllers"),
        ({axis: {"type": "pid", "kp": 1.0}}, {"no_such_axis.reference": np.ones(10)}, "columns"),
    ]
    if len(stage.axes) > 1:
        cases.append(({stage.axes[1]: {"type": "pid", "kp": 1.0}}, reference, "controllers"))
    for controllers, columns, field in cases:
        error = stage.expect_error(keys.STAGE_LOOP_RUN, stage.frame(columns, {"controllers": controllers}), "invalid")
        assert error.field == field, f"{controllers}, {list(columns)}: field {error.field!r} ({error.message})"
    error = stage.expect_error(keys.STAGE_LOOP_RUN, stage.frame(reference, {}), "invalid")
    assert error.field == "controllers", error
    error = stage.expect_error(keys.STAGE_LOOP_RUN, json.dumps({"controllers": {}}), "invalid")
    assert error.field == "payload", error
    assert stage.status().state == "idle" and stage.status().owner is None


def test_colocated_and_remote_loops_give_the_same_trajectory_bit_for_bit(stage):
    # Holds only on a deterministic plant: on hardware, two runs never measure the same noise.
    stage.require_simulated("co-located and remote placements agree bit for bit")
    stage.require("remote_loop")
    n = 1500
    references = _references(stage, n)
    colocated = _run(stage, references, reset=True, include_internal=True)
    opened = stage.query_json(keys.STAGE_LOOP_OPEN, {"axes": list(references), "reset": True, "watchdog_ms": 10_000})
    controllers = {axis: _pid(stage, axis) for axis in references}
    measured = opened["measured"]
    for k in range(n):
        commands = {axis: controllers[axis].step(measured[axis], float(references[axis][k])) for axis in references}
        payload = stage.frame({f"{axis}.command": [u] for axis, u in commands.items()}, {"loop": opened["loop"]})
        (reply,) = stage.query(keys.STAGE_LOOP_STEP, payload)
        if not reply.ok:
            raise stage.ReplyError(reply.error())
        measured = {name.split(".")[0]: float(v[0]) for name, v in frames.decode(reply.payload).columns.items()}
    remote = stage.stream(keys.STAGE_LOOP_CLOSE, json.dumps({"loop": opened["loop"]}))
    assert remote.summary.n_samples == colocated.summary.n_samples == n
    assert remote.summary.saturated == {axis: colocated.summary.saturated[axis] for axis in references}
    assert set(remote.columns) == set(colocated.columns) - {f"{axis}.reference" for axis in references}
    for name, values in remote.columns.items():
        assert values.tobytes() == colocated.columns[name].tobytes(), f"{name} differs between the placements"
