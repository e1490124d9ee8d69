"""A stage whose lease holder dies (SIGKILL) stops at once, goes safe and frees its lease (issue 12).

Real processes: a stage and a control service; a tracking run in each placement, the
control service killed while the stage runs it. The evidence is the stage's own: its
events (the abort names the holder that went, not the watchdog or the lease's expiry),
its status (idle, no owner) and a new lease taken by someone else at once. The remote
loop runs with a 60 s watchdog and the lease has a 30 s lifetime, so neither can be what
ended it.
"""

from __future__ import annotations

import json
import os
import signal
import threading
import time

import pytest

from services.bus import keys
from services.bus.config import open_session
from services.bus.rpc import RemoteError
from services.control.client import ControlClient
from services.stage.client import StageClient, list_stages
from stack.launch import free_port, start_service, stage_process, stop_process
from stack.settings import Settings

pytestmark = pytest.mark.service


@pytest.fixture(scope="module")
def stage(tmp_path_factory):
    settings = Settings(zenoh_port=free_port(), data_dir=tmp_path_factory.mktemp("var"), stage_id="own1",
                        control_id="own")
    with stage_process(settings):
        session = open_session(settings, listen=False, role="backend")  # it submits jobs, as the backend does
        deadline = time.monotonic() + 20
        while "own1" not in list_stages(session, timeout_s=0.5):
            assert time.monotonic() < deadline, "the stage never appeared"
        events: list[dict] = []
        subscriber = session.declare_subscriber(keys.stage("own1", keys.STAGE_EVENTS),
                                                lambda sample: events.append(json.loads(sample.payload.to_bytes())))
        yield settings, session, StageClient(session, "own1"), events
        subscriber.undeclare()
        session.close()


def _run(placement: str) -> dict:
    return {"stage": "own1", "placement": placement, "watchdog_ms": 60_000,
            "axes": {"x": {"controller": {"type": "pid", "kp": 0.02, "ki": 0.02},
                           "reference": {"type": "xt_reference", "params": {"n_samples": 3_000_000}}}}}


def _until(condition, what: str, timeout_s: float = 60.0):
    deadline = time.monotonic() + timeout_s
    while not (value := condition()):
        assert time.monotonic() < deadline, what
        time.sleep(0.02)
    return value


@pytest.mark.parametrize("placement", ["colocated", "remote"])
def test_a_killed_control_service_leaves_the_stage_safe_and_free(stage, placement):
    settings, session, client, events = stage
    control = start_service("control", settings, ready_line="control own ready", timeout_s=120)
    try:
        jobs = ControlClient(session, "own")
        _until(lambda: _answers(jobs), "the control service never answered")
        jobs.submit(_run(placement))
        _until(lambda: client.status().state == "running", "the run never started on the stage")
        status = client.status()
        assert status.owner and status.owner.startswith("control:own:")
        events.clear()
        os.kill(control.pid, signal.SIGKILL)  # the holder dies mid-run, its liveliness token with it
        control.wait()
        after = _until(lambda: (s := client.status()).state == "idle" and s.owner is None and s, "stage not freed")
        assert after.fault is None and all(value == 0.0 for value in after.last_applied.values())
        # The events are published before the stage answers idle, but on another path (pub/sub,
        # not query/reply): a status reply can arrive first, so wait for them (bounded).
        _until(lambda: any(event["event"] == "safe_state" for event in events), f"no safe_state event: {events}", 10)
        reasons = [event["detail"] for event in events if event["event"] == "aborted"]
        assert any("went away" in reason and "own/alive" in reason for reason in reasons), events
        assert not any(event["event"] == "watchdog" for event in events), events
        lease = client.acquire("test:next").lease  # no 30 s wait for the dead holder's lease
        client.release(lease)
    finally:
        stop_process(control)


def test_an_owner_key_without_a_token_is_refused_naming_the_field(stage):
    _, _, client, _ = stage
    with pytest.raises(RemoteError) as error:
        client.acquire("test:ghost", owner_alive="piezolab/control/ghost/alive")
    assert error.value.code == "invalid" and error.value.field == "owner_alive"
    # a wildcard is not one holder's token: the stage itself refuses it (not only our client's model)
    replies = list(client.session.get(keys.stage("own1", keys.STAGE_ACQUIRE), timeout=5.0,
                                      payload=json.dumps({"owner": "test:ghost", "owner_alive": "piezolab/**"})))
    error = json.loads(replies[0].err.payload.to_bytes())
    assert error["code"] == "invalid" and error["field"] == "owner_alive", error


def _answers(jobs: ControlClient) -> bool:
    try:
        jobs.runs()
        return True
    except RemoteError:
        return False
