"""Several hosts (client mode through a router) and two stacks side by side on one machine."""

import json
import time
import urllib.request

import numpy as np

from services.bus.config import open_session
from services.stage.client import StageClient, list_stages
from stack.launch import free_port, stage_process, start_service, stop_process
from stack.settings import Settings


def _wait_for_stage(session, stage_id, timeout_s=20.0, also=()):
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        found = list_stages(session, timeout_s=0.5)
        if stage_id in found and set(also) <= set(found):
            return found
        time.sleep(0.1)
    raise AssertionError(f"stage {stage_id} never appeared on the bus")


def test_stage_and_client_in_client_mode_through_a_router(tmp_path):
    port = free_port()
    # One data dir: the router, the stage and the client share its bus secret (services/bus/auth.py).
    router_settings = Settings(zenoh_mode="router", zenoh_port=port, data_dir=tmp_path)
    router = open_session(router_settings)  # a zenoh session opened in router mode
    try:
        client_settings = Settings(zenoh_mode="client", zenoh_connect=[f"tcp/127.0.0.1:{port}"], stage_id="routed",
                                   zenoh_port=free_port(), data_dir=tmp_path)
        with stage_process(client_settings):
            session = open_session(client_settings)
            try:
                _wait_for_stage(session, "routed")
                client = StageClient(session, "routed")
                assert client.info().id == "routed"
                recording = client.playback({"x": np.linspace(0, 5, 5000)}, reset=True)
                assert recording.columns["x.measured"].shape == (5000,)
                assert recording.columns["x.measured"][-1] > 10.0
                # The router really is in the path: the client session's only link is to it.
                assert [str(z) for z in session.info.routers_zid()] == [str(router.info.zid())]
                assert list(session.info.peers_zid()) == []
            finally:
                session.close()
    finally:
        router.close()


def test_two_stacks_side_by_side_do_not_see_each_other(tmp_path):
    stacks = []
    try:
        for name in ("a", "b"):
            settings = Settings(data_dir=tmp_path / name, http_port=free_port(), viser_port=free_port(),
                                zenoh_port=free_port(), stage_id=f"stage-{name}",
                                extra_stages=[f"extra-{name}:cc-actuator"])
            stacks.append((settings, start_service("up", settings, ready_line="Ctrl-C stops the stack")))
        for settings, _ in stacks:
            session = open_session(settings, listen=False)
            try:
                extra = settings.extra_stages[0].split(":")[0]
                found = _wait_for_stage(session, settings.stage_id, also=[extra])
                # its own two stages (the extra one started by `up` too), none of the other stack's
                assert found == sorted([settings.stage_id, extra]), \
                    f"stack {settings.stage_id} sees {found}"
            finally:
                session.close()
            assert settings.data_dir.is_dir()
            with urllib.request.urlopen(f"http://127.0.0.1:{settings.http_port}/api/health", timeout=10) as reply:
                health = json.loads(reply.read())
            assert health["status"] == "ok" and health["bus"]["endpoint"].endswith(f":{settings.zenoh_port}")
    finally:
        for _, process in stacks:
            stop_process(process)
    assert all(process.returncode == 0 for _, process in stacks), [p.returncode for _, p in stacks]
