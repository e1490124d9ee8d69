"""STOP (halt) and abort on a real stack (issue 12): the stage stops at once, the run keeps what it recorded.

``piezolab up`` on free ports; runs submitted over REST, aborted or halted while they run.
The evidence is the stage's own: the rows its loop had done when the abort reached it
(``summary.stop_requested_at``) against the rows it kept, and the log's columns against the
stage's count. No wall-clock assertions (the wall-time latency is in ``bench faults``).
"""

from __future__ import annotations

import time

import numpy as np
import pytest
from rest_client import request

from piezolab.control.compiled import STOP_CHECK_SAMPLES
from services.bus.config import open_session
from stack.launch import free_port, start_service, stop_process
from runlog.read import read_run
from stack.settings import Settings
from services.stage.client import StageClient, list_stages

pytestmark = pytest.mark.service

TERMINAL = ("succeeded", "failed", "aborted", "interrupted")


def pid_run(n_samples: int, placement: str) -> dict:
    return {"kind": "tracking", "stage": "xt1", "placement": placement,
            "axes": {"x": {"controller": {"type": "pid", "kp": 0.39, "ki": 0.12, "kd": 0.31},
                           "reference": {"type": "xt_reference", "params": {"n_samples": n_samples}}}}}


def wait_for(base, run_id, done, timeout_s=240.0):
    deadline = time.monotonic() + timeout_s
    while True:
        status, run, _ = request(base, "GET", f"/api/runs/{run_id}")
        assert status == 200, run
        if done(run):
            return run
        assert run["status"] not in TERMINAL, run
        assert time.monotonic() < deadline, f"run {run_id} still {run['status']} after {timeout_s} s"
        time.sleep(0.02)


def ended(base, run_id):
    deadline = time.monotonic() + 120
    while True:
        status, run, _ = request(base, "GET", f"/api/runs/{run_id}")
        if run["status"] in TERMINAL:
            return run
        assert time.monotonic() < deadline, run
        time.sleep(0.1)


@pytest.fixture(scope="module")
def stack(tmp_path_factory):
    settings = Settings(data_dir=tmp_path_factory.mktemp("var"), zenoh_port=free_port(), http_port=free_port(),
                        viser_port=free_port(), extra_stages=[])
    process = start_service("up", settings, ready_line="piezolab is up", timeout_s=180)
    try:
        yield settings, f"http://127.0.0.1:{settings.http_port}"
    finally:
        stop_process(process, timeout_s=30)


def _start(base, spec):
    status, run, _ = request(base, "POST", "/api/runs", spec)
    assert status == 201, run
    return wait_for(base, run["id"], lambda r: r["status"] == "running" and r["samples"] > 0)


def _assert_log_keeps_every_sample(settings, run, columns):
    n = run["summary"]["n_samples"]
    assert run["samples"] == n
    record = read_run(settings.data_dir / "runs" / f"{run['id']}.mcap")
    for name in columns:
        assert len(record.columns[name]) == n, name
        assert np.isfinite(record.columns[name]).all(), name


def _assert_partial_metrics(run, total):
    metrics = run["metrics"]["x"]
    assert metrics["partial"] is True and metrics["of"] == total
    assert metrics["samples"] == run["summary"]["n_samples"] - run["summary"]["preposition_samples"]
    assert metrics["max_err_um"] >= metrics["rms_err_um"] >= 0.0


def test_abort_stops_a_colocated_run_within_one_ms_of_stage_time_and_keeps_its_record(stack):
    settings, base = stack
    total = 3_000_000  # 100 s of stage time; ~10 s of compiled loop: aborted long before its end
    run = _start(base, pid_run(total, "colocated"))
    status, _, _ = request(base, "POST", f"/api/runs/{run['id']}/abort")
    assert status == 200
    run = ended(base, run["id"])
    assert run["status"] == "aborted" and "abort" in run["reason"]
    assert run["message"] == run["reason"]  # the end has the last word, not the request's "abort requested"
    summary = run["summary"]
    assert summary["aborted"] and summary["safe_ramp_samples"] > 0
    assert summary["stop_requested_at"] <= summary["n_samples"] <= summary["stop_requested_at"] + STOP_CHECK_SAMPLES
    assert summary["n_samples"] < total
    _assert_log_keeps_every_sample(settings, run, ["x.command", "x.applied", "x.measured", "x.reference", "x.position"])
    _assert_partial_metrics(run, total)


def test_abort_stops_a_remote_run_at_once_and_keeps_both_sides_of_its_record(stack):
    settings, base = stack
    total = 600_000  # minutes of lockstep steps: aborted after the first live chunks
    run = _start(base, pid_run(total, "remote"))
    status, _, _ = request(base, "POST", f"/api/runs/{run['id']}/abort")
    assert status == 200
    run = ended(base, run["id"])
    assert run["status"] == "aborted"
    summary = run["summary"]
    assert summary["aborted"] and summary["n_samples"] == summary["stop_requested_at"] < total
    assert summary["safe_ramp_samples"] > 0
    # client-side columns streamed live, stage-side ones merged after the loop: all of them, every row
    _assert_log_keeps_every_sample(settings, run, ["x.command", "x.measured", "x.reference", "x.applied", "x.position"])
    _assert_partial_metrics(run, total)


def test_stop_halts_the_stage_and_ends_its_run_aborted(stack):
    settings, base = stack
    run = _start(base, pid_run(3_000_000, "colocated"))
    status, halted, _ = request(base, "POST", "/api/stages/xt1/halt")
    assert status == 200 and halted == {"stage": "xt1", "run": run["id"]}
    run = ended(base, run["id"])
    assert run["status"] == "aborted" and "halted" in run["reason"] and run["message"] == run["reason"]
    assert run["summary"]["stop_requested_at"] <= run["summary"]["n_samples"] <= (
        run["summary"]["stop_requested_at"] + STOP_CHECK_SAMPLES)
    _assert_log_keeps_every_sample(settings, run, ["x.command", "x.applied", "x.measured"])
    status, body, _ = request(base, "POST", "/api/stages/nope/halt")
    assert status == 404, body


def test_an_abort_that_reaches_the_stage_before_the_loop_begins_ends_it_at_once(stack):
    settings, _ = stack
    session = open_session(settings, listen=False)
    try:
        deadline = time.monotonic() + 20
        while "xt1" not in list_stages(session, timeout_s=0.5):  # the new session meets the stack's peers
            assert time.monotonic() < deadline, "the stack's stage never appeared to this session"
        stage = StageClient(session, "xt1")
        lease = stage.acquire("test:early-abort").lease
        try:
            stage.abort()  # the run's abort came between the lease and loop/run
            recording = stage.run_colocated({"x": {"type": "pid", "kp": 0.39, "ki": 0.12}},
                                            {"x": np.full(3_000_000, 5.0)}, lease=lease)
        finally:
            stage.release(lease)
        assert recording.summary.aborted and recording.summary.n_samples == 0
        assert stage.status().state == "idle" and stage.status().owner is None
        # a new lease is not aborted: its loop runs in full
        lease = stage.acquire("test:early-abort").lease
        try:
            recording = stage.run_colocated({"x": {"type": "pid", "kp": 0.39, "ki": 0.12}},
                                            {"x": np.full(3000, 5.0)}, lease=lease)
        finally:
            stage.release(lease)
        assert not recording.summary.aborted and recording.summary.n_samples == 3000
    finally:
        session.close()
