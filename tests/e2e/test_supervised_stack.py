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

import pytest
from rest_client import request

from services.bus.config import open_session
from stack.launch import free_port, start_service, stop_process
from runlog.read import read_run
from stack.settings import Settings
from services.stage.client import StageClient, list_stages
from stack.launch import read_state, serving_child

pytestmark = pytest.mark.service

TERMINAL = ("succeeded", "failed", "aborted", "interrupted")


def child_pid(settings: Settings, role: str) -> int | None:
    return serving_child(settings.data_dir, role)


def up_state(settings: Settings) -> dict[str, dict]:
    """``up``'s own account of its children (<data_dir>/up.json), by name."""
    return {child["name"]: child for child in read_state(settings.data_dir)}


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
        yield process, f"http://127.0.0.1:{settings.http_port}", settings
    finally:
        stop_process(process, timeout_s=30)


def test_a_killed_control_service_is_restarted_and_its_run_ends_with_the_true_reason(stack):
    up, base, settings = stack
    # Its spare, started once the stack was up, stands by (imports done, kernels loaded). Waited
    # for before the run: on a loaded machine the spare can take longer than the whole run,
    # and the kill must land while the run is going.
    spare = until(lambda: (c := up_state(settings).get("control", {})).get("spare_ready") and c["spare_pid"],
                  "the control service's spare never stood by")
    status, run, _ = request(base, "POST", "/api/runs", pid_run(3_000_000))
    assert status == 201, run
    until(lambda: get_run(base, run["id"])["samples"] > 0, "the run never recorded")
    control = child_pid(settings, "control")
    assert control is not None
    assert up_state(settings)["control"]["pid"] == control and spare != control
    os.kill(control, signal.SIGKILL)
    ended = until(lambda: (r := get_run(base, run["id"]))["status"] in TERMINAL and r, "the run never ended")
    assert ended["status"] == "failed", ended
    assert "the control service 'control1' went away" in ended["reason"], ended["reason"]
    assert up.poll() is None  # the stack stayed up
    stage = until(lambda: (s := request(base, "GET", "/api/stages/xt1")[1])["state"] == "idle" and not s["owner"] and s,
                  "the stage was not freed")
    assert not stage["busy"]
    # every sample the stage recorded is in the log, also those the dead control service never relayed
    session = open_session(settings, listen=False)
    try:
        until(lambda: "xt1" in list_stages(session, timeout_s=0.5), "the stage never appeared to this session")
        kept = StageClient(session, "xt1").last_record()
    finally:
        session.close()
    assert kept.header["owner"].startswith("control:control1:") and 0 < kept.n_samples < 3_000_000
    assert ended["samples"] == kept.n_samples
    log = read_run(settings.data_dir / "runs" / f"{run['id']}.mcap")
    for name in ("x.command", "x.applied", "x.measured", "x.position"):
        assert log.columns[name].tobytes() == kept.columns[name].tobytes(), name
    restarted = until(lambda: (pid := child_pid(settings, "control")) not in (None, control) and pid,
                      "up did not start the control service again")
    assert restarted == spare  # the spare took over (no fresh start)
    until(lambda: (c := up_state(settings)["control"])["pid"] == spare and c["spare_pid"] not in (None, spare),
          "no new spare behind the one that took over")

    def next_run_succeeds():
        status, again, _ = request(base, "POST", "/api/runs", pid_run(1500))
        assert status == 201, again
        return until(lambda: (r := get_run(base, again["id"]))["status"] in TERMINAL and r, "the next run never ended")

    again = next_run_succeeds()
    if again["status"] != "succeeded":  # submitted while the new control service was still starting
        again = next_run_succeeds()
    assert again["status"] == "succeeded", again["reason"]


def test_models_identified_before_the_ident_service_restarts_still_control_after_it(stack):
    up, base, settings = stack
    status, run, _ = request(base, "POST", "/api/runs", {
        "kind": "identification", "stage": "xt1", "methods": ["sandwich"],
        "axes": {"x": {"signals": {"validation": {"type": "xt_validation", "params": {"n_samples": 3000}}}}}})
    assert status == 201, run
    identified = until(lambda: (r := get_run(base, run["id"]))["status"] in TERMINAL and r, "identification never ended",
                       timeout_s=400)
    assert identified["status"] == "succeeded", identified["reason"]
    model_id = identified["models"]["x"]["sandwich"]
    ident = child_pid(settings, "ident")
    os.kill(ident, signal.SIGKILL)  # its jobs (the REST model ids) were in memory only
    until(lambda: child_pid(settings, "ident") not in (None, ident), "up did not start the ident service again")
    tracking = {"kind": "tracking", "stage": "xt1",
                "axes": {"x": {"controller": {"type": "imc", "model": model_id, "a_f": 0.355, "reference": "auto"},
                               "reference": {"type": "xt_reference", "params": {"n_samples": 1500}}}}}

    def submitted():
        status, body, _ = request(base, "POST", "/api/runs", tracking)
        assert status in (201, 422, 503), body
        return body if status == 201 else None  # 422/503 only while the new ident service is still starting

    run = until(submitted, "the model was refused after the restart", timeout_s=120)
    ended = until(lambda: (r := get_run(base, run["id"]))["status"] in TERMINAL and r, "the tracking run never ended")
    assert ended["status"] == "succeeded", ended["reason"]
    assert ended["models"]["x"]["sandwich"] == model_id  # one model id: the one REST showed before


def test_a_killed_backend_comes_back_and_completes_the_log_of_the_run_it_was_writing(stack):
    up, base, settings = stack
    # The backend's spare stands by (imports done, app built): the backend is back within about a
    # second of its death, while the 3,000,000-sample job (~8 s of loop) still plays.
    until(lambda: up_state(settings).get("backend", {}).get("spare_ready"), "the backend's spare never stood by")
    status, run, _ = request(base, "POST", "/api/runs", pid_run(3_000_000))
    assert status == 201, run
    until(lambda: get_run(base, run["id"])["samples"] > 0, "the run never recorded")
    backend = child_pid(settings, "backend")
    os.kill(backend, signal.SIGKILL)  # its log is torn; its control job plays on with nobody watching

    def after_restart():
        try:
            return request(base, "GET", f"/api/runs/{run['id']}")[1]
        except OSError:
            return None

    until(lambda: (r := after_restart()) is not None and r["status"] == "interrupted", "not marked interrupted")
    session = open_session(settings, listen=False)
    try:
        until(lambda: "xt1" in list_stages(session, timeout_s=0.5), "the stage never appeared to this session")
        stage = StageClient(session, "xt1")
        until(lambda: stage.status().state == "idle", "the control job never ended")
        kept = stage.last_record()
    finally:
        session.close()
    # The backend that came back stopped the orphaned job before serving anything (its run is
    # over: interrupted), and the stage kept what it had recorded.
    assert 0 < kept.n_samples < 3_000_000
    completed = until(lambda: (r := get_run(base, run["id"]))["samples"] == kept.n_samples and r,
                      "the log was not completed", timeout_s=180)
    assert completed["status"] == "interrupted" and "completed" in completed["message"]
    log = read_run(settings.data_dir / "runs" / f"{run['id']}.mcap")
    assert log.complete
    for name in ("x.command", "x.applied", "x.measured", "x.reference", "x.position"):
        assert log.columns[name].tobytes() == kept.columns[name].tobytes(), name
    assert [e["state"] for e in log.events][-2:] == ["log_completed", "interrupted"]
