"""Each role does only its part on the bus: the access-control rules (services/bus/access.py).

Real Zenoh sessions on a free loopback port, in both topologies: clients of a real router,
each presenting one role's credentials from the stack's bus-secret (the router applies the
rules), and peers of the embedded default, each presenting its role's certificate on mutual
TLS links (every peer applies the rules). What the rules must refuse, each by a query that
a real stage or service would otherwise answer:

- a tool (or anything but a stage) declaring a queryable on a stage's key is never asked;
- a stage serving a control service's key (posing as the control service) is never asked;
- a stage cannot query a stage (it commands nothing) nor submit a job;
- the stack's own roles still do their part (the positive controls).

Outsiders without credentials are kept off by authentication (test_bus_auth.py).
"""

from __future__ import annotations

import time

import pytest

from services.bus.config import open_session
from stack.launch import free_port
from stack.settings import Settings

pytestmark = pytest.mark.service


@pytest.fixture(scope="module", params=["router", "peer"])
def bus(tmp_path_factory, request):
    data_dir = tmp_path_factory.mktemp("var")
    port = free_port()
    if request.param == "router":
        router = open_session(Settings(zenoh_mode="router", zenoh_port=port, data_dir=data_dir))
        member = Settings(zenoh_mode="client", zenoh_connect=[f"tcp/127.0.0.1:{port}"], data_dir=data_dir)
    else:  # the first peer takes the well-known port, as the first process of a stack does
        member = Settings(zenoh_port=port, data_dir=data_dir, extra_stages=[])
        assert member.bus_role_certificates
        router = None
    sessions = {role: open_session(member, role=role) for role in ("stage", "control", "ident", "backend", "tool")}
    sessions["another stage"] = open_session(member, role="stage")
    served = []

    def serve(role: str, key: str, answer: bytes) -> None:
        served.append(sessions[role].declare_queryable(key, lambda query: query.reply(key, answer)))

    serve("stage", "piezolab/stage/s1/info", b"the stage")
    serve("another stage", "piezolab/stage/s3/info", b"another stage")
    serve("tool", "piezolab/stage/s2/info", b"a tool posing as a stage")
    serve("control", "piezolab/control/c1/runs/list", b"the control service")
    serve("stage", "piezolab/control/c2/runs/submit", b"a stage posing as a control service")
    serve("ident", "piezolab/ident/i1/models/get", b"the ident service")
    time.sleep(1.0)  # declarations reach the router, or every peer
    yield sessions
    for queryable in served:
        queryable.undeclare()
    for session in sessions.values():
        session.close()
    if router is not None:
        router.close()


def _answers(session, key: str) -> list[bytes]:
    return [reply.ok.payload.to_bytes() for reply in session.get(key, timeout=1.5) if reply.ok is not None]


@pytest.mark.parametrize("role, key, answer", [
    ("backend", "piezolab/stage/s1/info", b"the stage"),
    ("control", "piezolab/stage/s1/info", b"the stage"),
    ("tool", "piezolab/stage/s1/info", b"the stage"),
    ("backend", "piezolab/stage/s3/info", b"another stage"),
    ("backend", "piezolab/control/c1/runs/list", b"the control service"),
    ("backend", "piezolab/ident/i1/models/get", b"the ident service"),
    ("control", "piezolab/ident/i1/models/get", b"the ident service"),
])
def test_the_stack_roles_do_their_part(bus, role, key, answer):
    assert _answers(bus[role], key) == [answer]


@pytest.mark.parametrize("role, key", [
    ("backend", "piezolab/stage/s2/info"),          # a tool's queryable on a stage key is dropped
    ("backend", "piezolab/control/c2/runs/submit"),  # a stage's queryable on a control key is dropped
    ("stage", "piezolab/stage/s3/info"),            # a stage commands no other stage
    ("stage", "piezolab/control/c1/runs/list"),     # nor talks to the control service
    ("tool", "piezolab/control/c1/runs/list"),      # only the backend submits jobs
    ("ident", "piezolab/stage/s1/info"),            # the ident service commands no stage
])
def test_what_a_role_may_not_do_is_dropped(bus, role, key):
    assert _answers(bus[role], key) == []
