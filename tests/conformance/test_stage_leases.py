"""Conformance: exclusive use — explicit leases, implicit ones, expiry (docs/stage-protocol.md §9)."""

import json
import time

import numpy as np

from services.bus import keys
from services.bus.messages import LeaseReply

A, B = "conformance-A", "conformance-B"


def _acquire(stage, owner, ttl_s=30.0):
    return LeaseReply.model_validate(stage.query_json(keys.STAGE_ACQUIRE, {"owner": owner, "ttl_s": ttl_s}))


def _playback(stage, lease=None, n=10):
    header = {"include_internal": False} | ({"lease": lease} if lease else {})
    axis = stage.axes[0]
    low, high = stage.input_range(axis)
    return stage.frame({f"{axis}.command": np.full(n, low + 0.25 * (high - low))}, header)


def test_a_lease_holder_has_the_stage_to_itself_until_it_releases(stage):
    lease = _acquire(stage, A)
    try:
        assert lease.lease and lease.owner == A and 0 < lease.expires_in_s <= 30.0
        assert stage.status().owner == A
        # B is refused, and the refusal names the holder.
        error = stage.expect_error(keys.STAGE_ACQUIRE, json.dumps({"owner": B}), "busy")
        assert A in error.message, error
        error = stage.expect_error(keys.STAGE_PLAYBACK, _playback(stage), "busy")
        assert A in error.message, error
        error = stage.expect_error(keys.STAGE_LOOP_OPEN, json.dumps({"axes": stage.axes[:1]}), "busy")
        assert A in error.message, error
        if "colocated_loop" in stage.info.capabilities:
            axis = stage.axes[0]
            run = stage.frame({f"{axis}.reference": np.ones(5)}, {"controllers": {axis: {"type": "pid", "kp": 0.1}}})
            error = stage.expect_error(keys.STAGE_LOOP_RUN, run, "busy")
            assert A in error.message, error
        # A wrong token is a lease error, not a way in.
        error = stage.expect_error(keys.STAGE_PLAYBACK, _playback(stage, lease="0123456789abcdef"), "lease")
        assert error.field == "lease", error
        # A works under its lease, and holds the stage across operations.
        result = stage.stream(keys.STAGE_PLAYBACK, _playback(stage, lease=lease.lease))
        assert result.summary.n_samples == 10
        assert stage.status().owner == A
        stage.expect_error(keys.STAGE_PLAYBACK, _playback(stage), "busy")
    finally:
        stage.query_json(keys.STAGE_RELEASE, {"lease": lease.lease})
    assert stage.status().owner is None
    error = stage.expect_error(keys.STAGE_RELEASE, json.dumps({"lease": lease.lease}), "lease")
    assert error.field == "lease", error
    # Released: B gets the stage.
    other = _acquire(stage, B)
    try:
        assert stage.status().owner == B
        stage.expect_error(keys.STAGE_PLAYBACK, _playback(stage, lease=lease.lease), "lease")
    finally:
        stage.query_json(keys.STAGE_RELEASE, {"lease": other.lease})


def test_the_token_not_the_owner_is_the_capability(stage):
    # status shows everyone the holder's owner string: it must not be a way to take the stage over.
    lease = _acquire(stage, A)
    try:
        assert stage.status().owner == A
        error = stage.expect_error(keys.STAGE_ACQUIRE, json.dumps({"owner": A}), "busy")
        assert A in error.message, error
        stage.expect_error(keys.STAGE_ACQUIRE, json.dumps({"owner": A, "lease": "0" * 32}), "busy")  # a guess is no token
        # The holder renews with its token and keeps it; the stage is still its own.
        renewed = LeaseReply.model_validate(stage.query_json(keys.STAGE_ACQUIRE, {"owner": A, "lease": lease.lease}))
        assert renewed.lease == lease.lease and renewed.owner == A
        result = stage.stream(keys.STAGE_PLAYBACK, _playback(stage, lease=lease.lease))
        assert result.summary.n_samples == 10
        assert lease.lease not in json.dumps(stage.query_json(keys.STAGE_STATUS, {}))
    finally:
        stage.query_json(keys.STAGE_RELEASE, {"lease": lease.lease})
    assert stage.status().owner is None


def test_an_operation_without_a_lease_holds_the_stage_only_while_it_runs(stage):
    result = stage.stream(keys.STAGE_PLAYBACK, _playback(stage))
    assert result.summary.n_samples == 10
    assert stage.status().owner is None, "the implicit lease ends with its operation"
    lease = _acquire(stage, A)
    stage.query_json(keys.STAGE_RELEASE, {"lease": lease.lease})


def test_a_lease_that_is_not_renewed_expires(stage):
    lease = _acquire(stage, A, ttl_s=0.5)
    stage.wait_status(lambda s: s.owner is None, "the 0.5 s lease expired", timeout_s=30)
    stage.expect_error(keys.STAGE_PLAYBACK, _playback(stage, lease=lease.lease), "lease")
    other = _acquire(stage, B)
    stage.query_json(keys.STAGE_RELEASE, {"lease": other.lease})


def test_a_long_operation_under_a_lease_keeps_it_beyond_its_ttl(stage):
    """Every operation under a lease renews it, a remote loop's steps included."""
    lease = _acquire(stage, A, ttl_s=1.0)
    try:
        if "remote_loop" in stage.info.capabilities:
            axis = stage.axes[0]
            low, high = stage.input_range(axis)
            opened = stage.query_json(keys.STAGE_LOOP_OPEN, {"axes": [axis], "lease": lease.lease, "watchdog_ms": 10_000})
            deadline = time.monotonic() + 2.5
            while time.monotonic() < deadline:
                step = stage.frame({f"{axis}.command": [low + 0.2 * (high - low)]}, {"loop": opened["loop"]})
                (reply,) = stage.query(keys.STAGE_LOOP_STEP, step)
                assert reply.ok, reply.error()
                time.sleep(0.02)
            assert stage.status().owner == A, "2.5 s of steps under a 1 s lease: the steps renewed it"
            stage.stream(keys.STAGE_LOOP_CLOSE, json.dumps({"loop": opened["loop"]}))
        else:
            deadline = time.monotonic() + 2.5
            while time.monotonic() < deadline:
                stage.stream(keys.STAGE_PLAYBACK, _playback(stage, lease=lease.lease))
                time.sleep(0.1)
        assert stage.status().owner == A
        stage.stream(keys.STAGE_PLAYBACK, _playback(stage, lease=lease.lease))
    finally:
        stage.query(keys.STAGE_RELEASE, json.dumps({"lease": lease.lease}))
