"""A service whose id is already on the bus refuses to start (issue 12); the one running is untouched."""

from __future__ import annotations

import subprocess
import sys
import time

import pytest

from services.bus.config import open_session
from services.bus.rpc import RemoteError
from services.control.client import ControlClient
from services.stage.client import StageClient, list_stages
from stack.launch import free_port, running, settings_env
from stack.settings import Settings

pytestmark = pytest.mark.service


def _second(role: str, settings: Settings) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "cli.main", role], env=settings_env(settings),
                          stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, timeout=180)


def test_a_second_stage_or_control_service_with_the_same_id_exits_and_the_first_keeps_serving(tmp_path):
    settings = Settings(zenoh_port=free_port(), data_dir=tmp_path, stage_id="dup1", control_id="dupc")
    with running(settings, ("stage", "stage dup1 ready"), ("control", "control dupc ready")):
        for role, what, ready in (("stage", "stage 'dup1'", "stage dup1 ready"),
                                  ("control", "control service 'dupc'", "control dupc ready")):
            second = _second(role, settings)
            assert second.returncode == 2, second.stdout
            assert f"{what} is already on the bus" in second.stdout and ready not in second.stdout
        session = open_session(settings, listen=False, role="backend")  # it submits jobs, as the backend does
        try:
            deadline = time.monotonic() + 20
            while "dup1" not in list_stages(session, timeout_s=0.5):
                assert time.monotonic() < deadline
            assert StageClient(session, "dup1").status().state == "idle"
            control = ControlClient(session, "dupc")
            while True:
                try:
                    control.runs()
                    break
                except RemoteError:
                    assert time.monotonic() < deadline
            job = control.submit({"stage": "dup1", "axes": {"x": {
                "controller": {"type": "pid", "kp": 0.02, "ki": 0.02},
                "reference": {"type": "xt_reference", "params": {"n_samples": 600}}}}})
            assert control.wait(job["job"], timeout_s=120)["status"] == "succeeded"  # "job not found" no more
        finally:
            session.close()
