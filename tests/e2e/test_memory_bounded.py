"""The backend's memory stays bounded under a fuzzer's mix of bad and good requests.

A fuzzing run once took the backend from 293 MB to 1.55 GB, and it stayed there. The
causes: ``simulate`` answered as many samples as it was sent (now at most 200,000, bodies
limited before parsing), and a tracking run's recorded chunks queued without bound in the
backend while its log was written (a co-located run records faster than that; the relay
now holds at most ``RELAY_MAX_FRAMES`` and fills the log in from the control service's
record), and freed memory stayed in glibc's per-thread malloc arenas (backend/memory.py:
two arenas, trimmed when a run ends). And the arenas grew: a long run's log filled in from
the control service's record fetched in one ~180 MB reply, which Zenoh receives in pieces
below malloc's mmap threshold, left that much free arena space for later requests' arrays to
fill and leave resident (ControlClient.record fetches 100,000 rows a reply), glibc's sliding
mmap threshold took arrays up to 32 MiB into the arenas too (memory.py pins it), and the
fill-in, encoded in one piece, took ~1 GB for a moment (RunLog encodes a slice at a time).
This test drives a few thousand requests of the kinds a fuzzer sends — invalid
specs, NaN, unknown ids, undecodable and oversized bodies, long signal previews, the
largest simulate, and real long tracking runs — and asserts the backend's resident set
afterwards is at most ``RSS_BOUND`` times what it was once started.
"""

from __future__ import annotations

import http.client
import json
import os
import time
import urllib.error
import urllib.request

import pytest
from rest_client import request

from services.launch import free_port, start_service, stop_process
from services.settings import Settings

pytestmark = pytest.mark.service

RSS_BOUND = 1.5  # the target: after the requests <= 1.5 x the RSS after start-up
ROUNDS = 220  # x 13 requests per round (15 every 10th) = 2,900 requests
LONG_RUN_SAMPLES = 3_000_000  # 100 s at 30 kHz: its chunks outpace the log writer


def _rss_mb(pid: int) -> float:
    with open(f"/proc/{pid}/status") as status:
        for line in status:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024
    raise AssertionError(f"no VmRSS for {pid}")


def _backend_pid(port: int) -> int:
    """The process listening on ``port`` (the backend ``piezolab up`` started), from /proc."""
    inode = None
    for table in ("/proc/net/tcp", "/proc/net/tcp6"):
        with open(table) as lines:
            next(lines)
            for line in lines:
                fields = line.split()
                if int(fields[1].rsplit(":", 1)[1], 16) == port and fields[3] == "0A":  # LISTEN
                    inode = fields[9]
    assert inode is not None, f"nothing listens on {port}"
    for pid in filter(str.isdigit, os.listdir("/proc")):
        try:
            for fd in os.listdir(f"/proc/{pid}/fd"):
                if os.readlink(f"/proc/{pid}/fd/{fd}") == f"socket:[{inode}]":
                    return int(pid)
        except OSError:
            continue
    raise AssertionError(f"no process holds the socket of port {port}")


@pytest.fixture(scope="module")
def stack(tmp_path_factory):
    settings = Settings(data_dir=tmp_path_factory.mktemp("var"), zenoh_port=free_port(), http_port=free_port(),
                        viser_port=free_port(), extra_stages=[])
    process = start_service("up", settings, ready_line="piezolab is up", timeout_s=240)
    try:
        yield f"http://127.0.0.1:{settings.http_port}", _backend_pid(settings.http_port)
    finally:
        stop_process(process, timeout_s=30)


def _send(base, method, path, data: bytes | None, content_type="application/json") -> int:
    http_request = urllib.request.Request(base + path, data=data, method=method,
                                          headers={"Content-Type": content_type} if data is not None else {})
    try:
        with urllib.request.urlopen(http_request, timeout=120) as response:
            response.read()
            return response.status
    except urllib.error.HTTPError as error:
        error.read()
        return error.code


def _announce(base, path, length) -> int:
    host, port = base.removeprefix("http://").split(":")
    connection = http.client.HTTPConnection(host, int(port), timeout=30)
    try:
        connection.putrequest("POST", path)
        connection.putheader("Content-Type", "application/json")
        connection.putheader("Content-Length", str(length))
        connection.endheaders()
        response = connection.getresponse()
        response.read()
        return response.status
    finally:
        connection.close()


def _tracking(n_samples, controller=None, **extra):
    return {"kind": "tracking", "stage": "xt1", **extra,
            "axes": {"x": {"controller": controller or {"type": "pid", "kp": 0.39, "ki": 0.12, "kd": 0.31},
                           "reference": {"type": "xt_reference", "params": {"n_samples": n_samples}},
                           "initial_offset_um": 3.0}}}


def _requests(base, i):
    """One round: what a fuzzer sends, bad and good."""
    j = lambda body: json.dumps(body).encode()  # noqa: E731
    yield _send(base, "POST", "/api/runs", j(_tracking(600, {"type": "bogus"})))
    yield _send(base, "POST", "/api/runs", j(_tracking(600, stage=f"../s{i}")))
    yield _send(base, "POST", "/api/runs", j(_tracking(600)).replace(b'"kp": 0.39', b'"kp": NaN'))
    yield _send(base, "POST", "/api/runs", b"\xff\xfe{" + bytes([i % 256]))
    if i % 10 == 0:  # the heavy ones: a long reference designed, then its controller refused; a long preview
        yield _send(base, "POST", "/api/runs", j(_tracking(9_000_000, {"type": "pid", "kp": 0.3, "gain": 1})))
        yield _send(base, "POST", "/api/signals/preview", j({"type": "swept_sine", "params": {"n_samples": 2_000_000 + i}}))
    yield _send(base, "POST", "/api/batches", j({"name": f"b{i}", "runs": [_tracking(600), {"kind": "x"}]}))
    yield _send(base, "POST", "/api/signals/preview", j({"type": "degenerated", "max_points": 200_000}))
    yield _send(base, "POST", "/api/models/job-000000000000/simulate", j({"u": [0.5] * 200_000}))
    yield _send(base, "POST", "/api/models/job-000000000000/simulate", j({"u": [0.5] * 200_001}))
    yield _announce(base, "/api/models/job-000000000000/simulate", 512 << 20)
    yield _send(base, "GET", f"/api/runs/run-{i:012x}", None)
    yield _send(base, "GET", "/api/runs", None)
    yield _send(base, "GET", "/api/stages", None)
    yield _send(base, "PUT", "/api/runs", j({}))


def test_rss_after_thousands_of_fuzzing_requests_stays_under_the_bound(stack):
    base, pid = stack
    start_rss = _rss_mb(pid)
    statuses: dict[int, int] = {}
    long_runs = []
    for i in range(ROUNDS):
        if i in (0, ROUNDS // 2):  # good runs that record faster than their log is written
            status, run, _ = request(base, "POST", "/api/runs", _tracking(LONG_RUN_SAMPLES))
            assert status == 201, run
            long_runs.append(run["id"])
        for status in _requests(base, i):
            statuses[status] = statuses.get(status, 0) + 1
    assert not [code for code in statuses if code >= 500], statuses
    deadline = time.monotonic() + 900
    for run_id in long_runs:
        while True:
            status, run, _ = request(base, "GET", f"/api/runs/{run_id}")
            if run["status"] in ("succeeded", "failed", "aborted", "interrupted"):
                break
            assert time.monotonic() < deadline, f"run {run_id} still {run['status']}"
            time.sleep(1.0)
        assert run["status"] == "succeeded" and run["samples"] >= LONG_RUN_SAMPLES, run
    end_rss = _rss_mb(pid)
    print(f"backend RSS: {start_rss:.0f} MB after start-up, {end_rss:.0f} MB after "
          f"{sum(statuses.values())} requests {statuses} ({end_rss / start_rss:.2f}x)")
    assert end_rss <= RSS_BOUND * start_rss, (start_rss, end_rss, statuses)
