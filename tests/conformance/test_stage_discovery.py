"""Conformance: liveliness and session tokens, info, status, request validation, abort when idle (docs/stage-protocol.md §3, §4, §7, §8, §12)."""

import json
import math
import re

from services.bus import keys
from services.bus.messages import StageInfo, StageStatus

AXIS_NAME = re.compile(r"^[A-Za-z0-9_-]+$")


def test_liveliness_token_is_declared_on_the_alive_key(stage):
    replies = list(stage.session.liveliness().get(keys.stage(stage.id, keys.STAGE_ALIVE), timeout=10.0))
    tokens = [str(reply.ok.key_expr) for reply in replies if reply.ok is not None]
    assert tokens == [keys.stage(stage.id, keys.STAGE_ALIVE)], f"liveliness tokens found: {tokens}"
    # The wildcard discovery of every stage finds it too.
    every = stage.session.liveliness().get(keys.all_stages(keys.STAGE_ALIVE), timeout=10.0)
    assert keys.stage(stage.id, keys.STAGE_ALIVE) in {str(r.ok.key_expr) for r in every if r.ok is not None}


def test_session_token_names_the_session_that_answers(stage):
    # §3: one token piezolab/stage/<id>/session/<zid>, <zid> the Zenoh id of the session that
    # answers the stage's queries (clients refuse answers from any other session).
    replies = stage.session.liveliness().get(keys.stage(stage.id, f"{keys.STAGE_SESSION}/*"), timeout=10.0)
    tokens = [str(reply.ok.key_expr) for reply in replies if reply.ok is not None]
    assert len(tokens) == 1, f"session tokens found: {tokens} (one expected)"
    answers = [reply for reply in stage.session.get(keys.stage(stage.id, keys.STAGE_INFO), timeout=10.0)
               if reply.ok is not None]
    assert answers and answers[0].replier_id is not None
    assert tokens[0] == keys.stage_session(stage.id, answers[0].replier_id.zid), \
        f"token {tokens[0]} does not name the answering session {answers[0].replier_id.zid}"


def test_info_validates_and_is_sane(stage):
    # No payload at all: a stage must answer info without a request body.
    info = StageInfo.model_validate(stage.query_json(keys.STAGE_INFO, None))
    assert info.id == stage.id
    assert re.fullmatch(r"1\.\d+", info.protocol_version), f"protocol_version {info.protocol_version!r} is not 1.x"
    assert math.isfinite(info.sample_rate) and info.sample_rate > 0
    assert info.axes, "a stage has at least one axis"
    names = [axis.name for axis in info.axes]
    assert len(set(names)) == len(names), f"axis names repeat: {names}"
    for axis in info.axes:
        assert AXIS_NAME.match(axis.name), f"axis name {axis.name!r} must be one key chunk without '.'"
        for label in ("input_range", "output_range", "sensor_range"):
            low, high = getattr(axis, label)
            assert math.isfinite(low) and math.isfinite(high) and low < high, f"{axis.name}.{label} = {(low, high)}"
        assert axis.input_unit == "V" and axis.output_unit == "um"
    assert 1 <= info.max_samples < 2**32 - 1, f"max_samples {info.max_samples} must fit a frame's uint32 n_samples"
    assert math.isfinite(info.watchdog_ms) and info.watchdog_ms > 0
    assert "playback" in info.capabilities, "every stage plays waveforms"
    assert len(set(info.capabilities)) == len(info.capabilities)
    if "colocated_loop" in info.capabilities:
        assert "pid" in info.controllers, f"a co-located executor runs at least 'pid', lists {info.controllers}"
    if not info.simulated:
        assert info.internal_signals == [], "internal signals are for simulated stages only"
    for signal in info.internal_signals:
        assert AXIS_NAME.match(signal) and signal not in ("command", "applied", "measured", "reference"), signal
    if stage.launched:
        assert info.simulated and info.capabilities == ["playback", "remote_loop", "colocated_loop"]


def test_info_accepts_an_empty_json_body(stage):
    assert StageInfo.model_validate(stage.query_json(keys.STAGE_INFO, {})).id == stage.id


def test_status_validates_and_describes_an_idle_stage(stage):
    status = StageStatus.model_validate(stage.query_json(keys.STAGE_STATUS, None))
    assert status.id == stage.id
    assert status.state == "idle" and status.operation is None and status.fault is None
    assert status.owner is None
    assert sorted(status.saturation_counts) == sorted(stage.axes)
    assert all(count >= 0 for count in status.saturation_counts.values())
    assert sorted(status.last_applied) == sorted(stage.axes)
    for axis, value in status.last_applied.items():
        low, high = stage.input_range(axis)
        assert math.isfinite(value) and low <= value <= high, f"{axis}: last applied {value} outside {low}..{high}"


def test_unknown_and_missing_request_fields_are_invalid(stage):
    error = stage.expect_error(keys.STAGE_ACQUIRE, json.dumps({"owner": "conformance", "colour": "red"}), "invalid")
    assert error.field == "colour", error
    error = stage.expect_error(keys.STAGE_ACQUIRE, json.dumps({"ttl_s": 5}), "invalid")
    assert error.field == "owner", error
    error = stage.expect_error(keys.STAGE_ACQUIRE, json.dumps({"owner": "conformance", "ttl_s": 0}), "invalid")
    assert error.field == "ttl_s" and error.limit == 0, error
    error = stage.expect_error(keys.STAGE_ACQUIRE, b"{not json", "invalid")
    assert stage.status().owner is None, "a rejected acquire must not take the stage"


def test_abort_when_idle_reports_nothing_was_running(stage):
    assert stage.abort() == {"aborted": False}
    assert stage.status().state == "idle"
