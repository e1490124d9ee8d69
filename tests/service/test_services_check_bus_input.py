"""The control and identification services check what they receive on the bus as strictly as the backend.

A job can reach them without the backend (a session with the bus credentials, a script):
NaN and infinities, a stage id that is no key chunk, an unknown hysteresis family or a
dataset id that is none are refused with ``invalid`` naming the field, before any job is
queued. Real ident and control processes on a free loopback port.
"""

from __future__ import annotations

import json

import pytest

from services.bus import keys
from services.bus.config import open_session
from services.bus.rpc import RemoteError, call
from services.launch import free_port, running
from services.settings import Settings

pytestmark = pytest.mark.service


@pytest.fixture(scope="module")
def bus(tmp_path_factory):
    settings = Settings(data_dir=tmp_path_factory.mktemp("var"), zenoh_port=free_port(), extra_stages=[])
    with running(settings, ("ident", f"ident {settings.ident_id} ready"), ("control", f"control {settings.control_id} ready")):
        session = open_session(settings, listen=False, role="backend")  # it submits jobs, as the backend does
        try:
            yield settings, session
        finally:
            session.close()


def _tracking(**changes):
    body = {"stage": "xt1", "axes": {"x": {"controller": {"type": "pid", "kp": 0.3},
                                           "reference": {"type": "xt_reference"}, "initial_offset_um": 3.0}}}
    body.update(changes)
    return json.dumps(body)


def _refused(session, key, payload: str):
    with pytest.raises(RemoteError) as refused:
        call(session, key, payload=payload.encode(), timeout_s=60)  # a loaded machine answers late, not wrongly
    assert refused.value.code == "invalid", refused.value
    return refused.value.field or str(refused.value)


def test_the_control_service_refuses_what_the_backend_refuses(bus):
    settings, session = bus
    submit = keys.service("control", settings.control_id, "runs/submit")
    assert _refused(session, submit, _tracking().replace('"initial_offset_um": 3.0', '"initial_offset_um": NaN')) == \
        "axes.x.initial_offset_um"
    assert _refused(session, submit, _tracking(watchdog_ms=1.0).replace('"watchdog_ms": 1.0', '"watchdog_ms": Infinity')) \
        == "watchdog_ms"
    assert _refused(session, submit, _tracking(stage="../xt1")) == "stage"
    listed = call(session, keys.service("control", settings.control_id, "runs/list"), timeout_s=60)
    assert listed["data"] == []  # nothing was queued


def test_the_ident_service_refuses_what_the_backend_refuses(bus):
    settings, session = bus
    submit = keys.service("ident", settings.ident_id, "jobs/submit")
    job = {"method": "hammerstein", "datasets": {"sweep": "ds-000000000000"}}
    assert "options.family" in _refused(session, submit, json.dumps({**job, "options": {"family": "bogus"}}))
    assert _refused(session, submit, json.dumps({**job, "datasets": {"sweep": "../x"}})) == "datasets.sweep"
    listed = call(session, keys.service("ident", settings.ident_id, "jobs/list"), timeout_s=60)
    assert listed["data"] == []
