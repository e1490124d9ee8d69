"""``piezolab up`` keeps its stack up when a child dies (issue 12): restart, runs marked, stage safe.

A real stack on free ports; its control service killed (SIGKILL) in the middle of a
co-located run. The run must end with the true reason, the stage must be idle and free
(its controller's token went: it stopped and ramped to safe by itself), ``up`` must have
started a new control service, and a new run must succeed without anyone restarting
anything.
"""

from __future__ import annotations

import os
import signal
import time
from pathlib import Path

import pytest
from rest_client import request

from services.launch import free_port, start_service, stop_process
from services.settings import Settings

pytestmark = pytest.mark.service

TERMINAL = ("succeeded", "failed", "aborted", "interrupted")


def children_of(pid: int) -> dict[int, str]:
    """The processes ``pid`` started (Linux /proc), with their command lines."""
    found = {}
    for task in Path(f"/proc/{pid}/task").iterdir():
        for child in (task / "children").read_text().split():
            try:
                found[int(child)] = Path(f"/proc/{child}/cmdline").read_bytes().replace(b"\0", b" ").decode()
            except FileNotFoundError:  # gone meanwhile
                pass
    return found


def child_pid(up_pid: int, role: str) -> int | None:
    return next((pid for pid, command in children_of(up_pid).items() if f"services.cli {role}" in command), None)


def until(condition, what: str, timeout_s: float = 120.0):
    deadline = time.monotonic() + timeout_s
    while not (value := condition()):
        assert time.monotonic() < deadline, what
        time.sleep(0.05)
    return value


def pid_run(n_samples: int) -> dict:
    return {"kind": "tracking", "stage": "xt1",
            "axes": {"x": {"controller": {"type": "pid", "kp": 0.39, "ki": 0.12, "kd": 0.31},
                           "reference": {"type": "xt_reference", "params": {"n_samples": n_samples}}}}}


def get_run(base, run_id):
    status, run, _ = request(base, "GET", f"/api/runs/{run_id}")
    assert status == 200, run
    return run


@pytest.fixture()
def stack(tmp_path):
    settings = Settings(data_dir=tmp_path / "var", zenoh_port=free_port(), http_port=free_port(),
                        viser_port=free_port(), extra_stages=[])
    process = start_service("up", settings, ready_line="piezolab is up", timeout_s=180)
    try:
        yield process, f"http://127.0.0.1:{settings.http_port}"
    finally:
        stop_process(process, timeout_s=30)


def test_a_killed_control_service_is_restarted_and_its_run_ends_with_the_true_reason(stack):
    up, base = stack
    status, run, _ = request(base, "POST", "/api/runs", pid_run(3_000_000))
    assert status == 201, run
    until(lambda: get_run(base, run["id"])["samples"] > 0, "the run never recorded")
    control = child_pid(up.pid, "control")
    assert control is not None
    os.kill(control, signal.SIGKILL)
    ended = until(lambda: (r := get_run(base, run["id"]))["status"] in TERMINAL and r, "the run never ended")
    assert ended["status"] == "failed", ended
    assert "the control service 'control1' went away" in ended["reason"], ended["reason"]
    assert up.poll() is None  # the stack stayed up
    stage = until(lambda: (s := request(base, "GET", "/api/stages/xt1")[1])["state"] == "idle" and not s["owner"] and s,
                  "the stage was not freed")
    assert not stage["busy"]
    restarted = until(lambda: (pid := child_pid(up.pid, "control")) not in (None, control) and pid,
                      "up did not start the control service again")
    assert restarted != control

    def next_run_succeeds():
        status, again, _ = request(base, "POST", "/api/runs", pid_run(1500))
        assert status == 201, again
        return until(lambda: (r := get_run(base, again["id"]))["status"] in TERMINAL and r, "the next run never ended")

    again = next_run_succeeds()
    if again["status"] != "succeeded":  # submitted while the new control service was still starting
        again = next_run_succeeds()
    assert again["status"] == "succeeded", again["reason"]
