"""The control and identification services check what they receive on the bus as strictly as the backend.

A job can reach them without the backend (a session with the backend's bus credentials, a
script): NaN and infinities, a stage id that is no key chunk, a controller type that is none,
a controller field its type does not have, a reference that cannot be designed, an unknown
hysteresis family or a dataset id that is none are refused with ``invalid`` naming the field,
before any job is queued. The control service's controller checks are the backend's own
(services/control/checks.py). Real stage, ident and control processes on a free loopback port.
"""

from __future__ import annotations

import json
import time

import pytest

from services.bus import keys
from services.bus.config import open_session
from services.bus.rpc import RemoteError, call
from stack.launch import free_port, running
from services.stage.client import list_stages
from stack.settings import Settings

pytestmark = pytest.mark.service


@pytest.fixture(scope="module")
def bus(tmp_path_factory):
    settings = Settings(data_dir=tmp_path_factory.mktemp("var"), zenoh_port=free_port(), extra_stages=[])
    with running(settings, ("stage", f"stage {settings.stage_id} ready"), ("ident", f"ident {settings.ident_id} ready"),
                 ("control", f"control {settings.control_id} ready")):
        session = open_session(settings, listen=False, role="backend")  # it submits jobs, as the backend does
        try:
            # This new session meets the services by gossip: until it has, a query finds no
            # queryable and ends at once, unanswered (which is not a refusal).
            deadline = time.monotonic() + 30
            for role, service_id in (("control", settings.control_id), ("ident", settings.ident_id)):
                while True:
                    try:
                        call(session, keys.service(role, service_id, "jobs/list" if role == "ident" else "runs/list"),
                             timeout_s=5)
                        break
                    except RemoteError:
                        assert time.monotonic() < deadline, f"the {role} service never answered"
                        time.sleep(0.1)
            while settings.stage_id not in list_stages(session, timeout_s=0.5):
                assert time.monotonic() < deadline, "the stage never appeared"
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
    assert _refused(session, submit, _tracking(stage="nostage1")) == "stage"

    def axis(controller=None, reference=None):
        x = {"controller": controller or {"type": "pid", "kp": 0.3}, "reference": reference or {"type": "xt_reference"}}
        return _tracking(axes={"x": x})

    assert _refused(session, submit, axis({"type": "bogus", "kp": 0.3})) == "axes.x.controller.type"
    assert _refused(session, submit, axis({"type": "pid", "kp": 0.3, "gain": 1.0})) == "axes.x.controller"
    assert _refused(session, submit, axis({"type": "pid", "kp": 0.3}).replace('"kp": 0.3', '"kp": NaN')) == \
        "axes.x.controller.kp"
    assert _refused(session, submit, axis({"type": "imc", "a_f": 0.3}).replace('"a_f": 0.3', '"a_f": "abc"')).startswith(
        "axes.x.controller")
    reference = {"type": "xt_reference", "params": {"n_samples": 1000}}
    assert "n_samples" in _refused(session, submit, axis(reference=reference).replace("1000", "Infinity"))
    assert _refused(session, submit, axis(reference={"type": "no_such_signal"})).startswith("axes.x.reference")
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
