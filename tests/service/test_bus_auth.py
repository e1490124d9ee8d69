"""Only the stack's own sessions join its bus, and a second replier on a stage key is caught.

A real stage process on a free loopback port with the default ``bus_auth = "auto"``: the
credentials, and mutual TLS with the stack's role certificates (services/bus/certs.py).
The attacks of the issue, each refused: a session without the credentials, with a wrong
password, with the password but a certificate of another CA, or with the stack's
certificates but not its password sees no stage, cannot query or command it, and a
queryable it declares on the stage's key never answers the stack's clients. An insider with the credentials that
declares a second queryable on the stage's key (it must hold a stage's credentials: the
access rules drop a queryable on a stage key from any other role, test_bus_roles.py) makes
the stack's client fail loudly instead of using its replies.
"""

from __future__ import annotations

import json
import shutil
import time
from concurrent.futures import ThreadPoolExecutor

import pytest
import zenoh

from services.bus import keys
from services.bus.auth import ROLES, SECRET_FILE, bus_credentials, user_of
from services.bus.certs import CERTS_DIR
from services.bus.config import open_session
from services.stage.client import StageClient, StageError, list_stages
from stack.launch import free_port, stage_process
from stack.settings import Settings

pytestmark = pytest.mark.service


@pytest.fixture(scope="module")
def stack(tmp_path_factory):
    settings = Settings(data_dir=tmp_path_factory.mktemp("var"), zenoh_port=free_port(), extra_stages=[])
    with stage_process(settings):
        session = open_session(settings, listen=False)
        try:
            deadline = time.monotonic() + 30
            while settings.stage_id not in list_stages(session, timeout_s=1.0):
                assert time.monotonic() < deadline, "the stage did not come up"
            yield settings, session
        finally:
            session.close()


def _outsider(settings, **changes):
    """A session of someone who reaches the port but is not the stack: no credentials, or wrong ones."""
    return open_session(settings.model_copy(update=changes), listen=False)


def test_the_secret_is_private_and_shared_by_the_stack(stack, tmp_path):
    settings, session = stack
    path = settings.data_dir / SECRET_FILE
    assert path.stat().st_mode & 0o777 == 0o600
    lines = path.read_text().splitlines()
    # one line per role, each with its own password
    assert [line.split(":")[0] for line in lines] == [user_of(role) for role in ROLES]
    assert len({line.split(":", 1)[1] for line in lines}) == len(ROLES)
    for role in ROLES:
        user, password, dictionary = bus_credentials(settings, role)
        assert dictionary == path and f"{user}:{password}" in lines and len(password) >= 32
    assert StageClient(session, settings.stage_id, timeout_s=5).info().id == settings.stage_id


@pytest.mark.parametrize("outsider", ["no credentials", "wrong password", "the password, another CA's certificate",
                                      "the certificates, not the password"])
def test_a_session_without_the_credentials_can_neither_see_nor_command_the_stage(stack, tmp_path, outsider):
    settings, session = stack
    if outsider == "no credentials":
        changes = {"bus_auth": "off"}
    elif outsider == "wrong password":
        changes = {"bus_secret": "not-the-stack-s-password-0123456789", "data_dir": tmp_path}
    elif outsider == "the password, another CA's certificate":  # its own bus-tls/ is generated in tmp_path
        shutil.copy(settings.data_dir / SECRET_FILE, tmp_path / SECRET_FILE)
        changes = {"data_dir": tmp_path}
    else:
        shutil.copytree(settings.data_dir / CERTS_DIR, tmp_path / CERTS_DIR)
        changes = {"data_dir": tmp_path}  # its own bus-secret is generated in tmp_path
    rogue = _outsider(settings, **changes)
    try:
        time.sleep(1.0)  # time to try and join
        assert list_stages(rogue, timeout_s=1.0) == []
        client = StageClient(rogue, settings.stage_id, timeout_s=2.0)
        with pytest.raises(StageError) as unanswered:
            client.status()
        assert unanswered.value.reply.code == "not_found"
        with pytest.raises(StageError):
            client.abort()
        with pytest.raises(StageError):
            client.acquire("rogue")
        # Its fake status queryable never answers the stack's own clients.
        fake = rogue.declare_queryable(keys.stage(settings.stage_id, keys.STAGE_STATUS),
                                       lambda query: query.reply(query.key_expr, json.dumps({"state": "fault"})))
        try:
            time.sleep(0.5)
            for _ in range(5):
                assert StageClient(session, settings.stage_id, timeout_s=5).status().state != "fault"
        finally:
            fake.undeclare()
    finally:
        rogue.close()
    assert StageClient(session, settings.stage_id, timeout_s=5).status().owner is None


def test_a_second_replier_on_the_stage_key_fails_the_operation_loudly(stack):
    settings, session = stack
    # has a stage's credentials (another stage's, stolen): neither auth nor the rules can stop it
    insider = open_session(settings, listen=False, role="stage")
    try:
        fake = insider.declare_queryable(
            keys.stage(settings.stage_id, keys.STAGE_STATUS),
            lambda query: query.reply(query.key_expr, json.dumps({"id": settings.stage_id, "state": "fault",
                                                                  "saturation_counts": {}, "last_applied": {}})))
        try:
            time.sleep(0.5)
            with pytest.raises(StageError) as refused:
                StageClient(session, settings.stage_id, timeout_s=5).status()
            # whichever answers first: the fake is not the stage's session, or there are two repliers
            message = refused.value.reply.message
            assert any(words in message for words in ("two repliers", "replies to one request", "which is not the stage"))
        finally:
            fake.undeclare()
        time.sleep(0.5)
        assert StageClient(session, settings.stage_id, timeout_s=5).status().state == "idle"
    finally:
        insider.close()


def test_a_second_replier_on_loop_steps_ends_the_remote_loop(stack):
    settings, session = stack
    client = StageClient(session, settings.stage_id, timeout_s=5)
    loop = client.open_loop(["x"], watchdog_ms=10_000)
    insider = open_session(settings, listen=False, role="stage")
    try:
        low, high = client.info().axes[0].input_range
        loop.step({"x": (low + high) / 2})
        fake = insider.declare_queryable(keys.stage(settings.stage_id, keys.STAGE_LOOP_STEP),
                                         lambda query: query.reply(query.key_expr, b"fake"))
        try:
            time.sleep(0.5)
            with pytest.raises(StageError) as refused:
                for _ in range(2000):  # until the fake answers first (it does, within a few steps)
                    loop.step({"x": (low + high) / 2})
            assert "two repliers" in refused.value.reply.message
        finally:
            fake.undeclare()
    finally:
        insider.close()
        client.abort()
        try:
            loop.close()
        except StageError:
            pass
        deadline = time.monotonic() + 10
        while client.status().owner is not None and time.monotonic() < deadline:
            time.sleep(0.1)


@pytest.mark.parametrize("bus_auth", ["usrpwd", "auto"])
def test_authenticated_peers_that_meet_by_gossip_all_reach_each_other(tmp_path, bus_auth):
    """Six peers of one stack, started together as ``piezolab up`` starts its services: every
    one reaches every other. Two peers that dial each other at once over user/password
    authentication end up with no link at all (Zenoh refuses to merge the two transports), which
    left about one stack in six with a backend that could not reach its stage; only the peer with
    the greater Zenoh id dials now. Several rounds, since the race was one of timing.

    With the credentials only, each peer answers every other's query. With the role
    certificates (the default) the rules let a role serve only its own keys, so the peers are
    two of each serving role and each sees every other's liveliness token: peers forward no
    other peer's declarations, so a token seen is a link."""
    roles = ["stage", "control", "ident"] * 2
    prefixes = {"stage": "piezolab/stage", "control": "piezolab/control", "ident": "piezolab/ident"}
    for round_ in range(5):
        settings = Settings(data_dir=tmp_path / f"var{round_}", zenoh_port=free_port(), extra_stages=[],
                            bus_auth=bus_auth)
        first = open_session(settings, role=roles[0])  # the one on the well-known port, as the stage is
        with ThreadPoolExecutor(5) as pool:  # the others at once, so that they meet by gossip together
            sessions = [first, *pool.map(lambda role: open_session(settings, role=role), roles[1:])]
        try:
            if bus_auth == "usrpwd":
                targets = [f"piezolab/test/mesh/{index}" for index in range(len(sessions))]
                declared = [session.declare_queryable(key, lambda query, index=index: query.reply(query.key_expr,
                                                                                                    str(index)))
                            for index, (session, key) in enumerate(zip(sessions, targets))]
            else:
                targets = [f"{prefixes[role]}/mesh{index}/alive" for index, role in enumerate(roles)]
                declared = [session.liveliness().declare_token(key) for session, key in zip(sessions, targets)]

            def reached(session, key) -> bool:
                replies = (session.get(key, timeout=2.0) if bus_auth == "usrpwd"
                           else session.liveliness().get(key, timeout=2.0))
                return any(reply.ok is not None for reply in replies)

            missing = []
            for asker, session in enumerate(sessions):
                for target, key in enumerate(targets):
                    deadline = time.monotonic() + 10
                    while not reached(session, key):
                        if time.monotonic() > deadline:
                            missing.append((asker, target))
                            break
                        time.sleep(0.1)
            assert not missing, f"round {round_}: (asker, target) pairs with no route: {missing}"
            for item in declared:
                item.undeclare()
        finally:
            for session in sessions:
                session.close()


@pytest.mark.parametrize("session_token", ["none", "another session's"])
def test_an_answer_from_a_session_that_is_not_the_stage_is_refused(stack, session_token):
    """An insider that announces a stage (its alive token) and answers for it, but is not the
    session named by the stage's session token, is refused: its answer is never used."""
    settings, session = stack
    insider = open_session(settings, listen=False, role="stage")
    declared = []
    try:
        declared.append(insider.liveliness().declare_token(keys.stage("ghost1", keys.STAGE_ALIVE)))
        if session_token != "none":  # it names the real client's session as the stage's
            declared.append(insider.liveliness().declare_token(keys.stage_session("ghost1", session.info.zid())))
        declared.append(insider.declare_queryable(keys.stage("ghost1", keys.STAGE_INFO),
                                                  lambda query: query.reply(query.key_expr, b"{}")))
        time.sleep(0.5)
        assert "ghost1" in list_stages(session, timeout_s=1.0)
        with pytest.raises(StageError) as refused:
            StageClient(session, "ghost1", timeout_s=3).info()
        assert "which is not the stage" in refused.value.reply.message
        assert str(insider.info.zid()) in refused.value.reply.message
    finally:
        for item in declared:
            item.undeclare()
        insider.close()
    # The real stage names its session and is answered as before.
    client = StageClient(session, settings.stage_id, timeout_s=5)
    assert client.info().id == settings.stage_id
    assert client._stage_sessions and len(client._stage_sessions) == 1
