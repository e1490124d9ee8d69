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
This test drives 10,000 requests of the kinds a fuzzer sends, from a few keep-alive
connections at once — invalid specs, NaN, unknown ids, undecodable and oversized bodies,
long signal previews, and good ones: reads, previews, the largest ``simulate`` (200,000
samples in, 200,000 out) of a model identified on the simulated stage, short and long real
tracking runs — and asserts the backend's resident set afterwards is at most ``RSS_BOUND``
times what it was once started.
"""

from __future__ import annotations

import http.client
import json
import os
import threading
import time
from collections import Counter
from concurrent.futures import ThreadPoolExecutor

import pytest
from rest_client import announced_body, request, wait_for_run

from stack.launch import free_port, start_service, stop_process
from stack.settings import Settings

pytestmark = pytest.mark.service

RSS_BOUND = 1.5  # the target: after the requests <= 1.5 x the RSS after start-up
REQUESTS = 10_000  # the count: "RSS after 10,000 fuzzing requests"
CONNECTIONS = 4  # clients at once, each on its own keep-alive connection
LONG_RUN_SAMPLES = 3_000_000  # 100 s at 30 kHz: its chunks outpace the log writer
SIMULATE_MAX = 200_000  # the most samples simulate takes (backend/routes/models.py)
# A model to simulate: an identification run on the simulated stage (short validation record).
IDENT_SPEC = {"kind": "identification", "stage": "xt1", "methods": ["arx", "sandwich"], "options": {"family": "bw"},
              "axes": {"x": {"signals": {"validation": {"type": "xt_validation", "params": {"n_samples": 3000}}}}}}


def _rss_mb(pid: int, field: str = "VmRSS") -> float:
    with open(f"/proc/{pid}/status") as status:
        for line in status:
            if line.startswith(f"{field}:"):
                return int(line.split()[1]) / 1024
    raise AssertionError(f"no {field} for {pid}")


def _settled_rss_mb(pid: int, timeout_s: float = 60.0) -> float:
    """The RSS once start-up is over: "up" is said before the backend's lifespan has finished warming
    up in the background (the decimation kernel: ~15 MB, a second or two later); steady for 3 s."""
    deadline = time.monotonic() + timeout_s
    readings = [_rss_mb(pid)]
    while time.monotonic() < deadline:
        time.sleep(1.0)
        readings.append(_rss_mb(pid))
        if len(readings) >= 4 and max(readings[-4:]) - min(readings[-4:]) < 1.0:
            break
    return readings[-1]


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
                        viser_port=free_port(), extra_stages=[], standby=False)  # no spares: CPU for the test
    process = start_service("up", settings, ready_line="piezolab is up", timeout_s=240)
    try:
        yield f"http://127.0.0.1:{settings.http_port}", _backend_pid(settings.http_port)
    finally:
        stop_process(process, timeout_s=30)


class Client:
    """One keep-alive HTTP/1.1 connection per thread (what a fuzzer's workers hold), reopened when the
    server closes it (an error reply may close it: the backend does not read a refused body)."""

    def __init__(self, base: str) -> None:
        self.host, port = base.removeprefix("http://").split(":")
        self.port = int(port)
        self.local = threading.local()

    def _connection(self) -> http.client.HTTPConnection:
        if getattr(self.local, "connection", None) is None:
            self.local.connection = http.client.HTTPConnection(self.host, self.port, timeout=120)
        return self.local.connection

    def send(self, method: str, path: str, data: bytes | None = None, content_type: str = "application/json",
             *, body: bool = False) -> tuple[int, bytes | None]:
        for attempt in (1, 2):
            connection = self._connection()
            try:
                headers = {"Content-Type": content_type} if data is not None else {}
                connection.request(method, path, body=data, headers=headers)
                response = connection.getresponse()
                payload = response.read()
                if response.will_close:
                    connection.close()
                    self.local.connection = None
                return response.status, payload if body else None
            except (http.client.RemoteDisconnected, ConnectionResetError, BrokenPipeError):
                # the server closed the idle connection just as we sent: send once more on a new one
                connection.close()
                self.local.connection = None
                if attempt == 2:
                    raise
        raise AssertionError("unreachable")

    def announce(self, path: str, length: int) -> int:
        """A POST that announces ``length`` bytes and sends none: refused on Content-Length alone."""
        return announced_body(f"http://{self.host}:{self.port}", path, length)[0]


def _tracking(n_samples, controller=None, **extra):
    return {"kind": "tracking", "stage": "xt1", **extra,
            "axes": {"x": {"controller": controller or {"type": "pid", "kp": 0.39, "ki": 0.12, "kd": 0.31},
                           "reference": {"type": "xt_reference", "params": {"n_samples": n_samples}},
                           "initial_offset_um": 3.0}}}


def _j(body) -> bytes:
    return json.dumps(body).encode()


class Fuzz:
    """Request ``i`` of the 10,000: every 100 hold the largest simulate of each real model (200 with
    200,000 samples back) and of an unknown one (404), one sample too many (422), the largest preview,
    a 512 MiB announced body (413); every 500 a 9,000,000-sample reference designed and then refused
    and a 2,000,000-sample preview; every 250 a good short run; the rest light, bad and good."""

    LIGHT = ("bogus controller", "stage path", "NaN", "undecodable", "bad batch", "simulate 2,000", "simulate NaN",
             "simulate empty", "model", "unknown run", "run", "runs", "stages", "preview", "wrong method",
             "text/plain")
    ON_A_MODEL = {"simulate 2,000", "simulate NaN", "simulate empty", "model"}

    def __init__(self, client: Client, run_id: str) -> None:
        self.client, self.run_id = client, run_id
        self.models: list[str] = []  # the identified models, once the identification run has ended
        big = [0.5 + 0.4 * ((k % 400) / 400) for k in range(SIMULATE_MAX)]  # a ramp within the models' range
        self.largest = _j({"u": big})
        self.too_many = _j({"u": big + [0.5]})
        self.small = _j({"u": big[:2000]})
        self.largest_replies: list[int] = []  # the samples in each reply to the largest simulate
        self.runs: list[str] = []  # the good runs' ids

    def needs_model(self, i: int) -> bool:
        return i % 100 in (0, 10, 40, 50) or (not self._heavy(i) and self.LIGHT[i % len(self.LIGHT)] in self.ON_A_MODEL)

    @staticmethod
    def _heavy(i: int) -> bool:
        return i % 100 in (0, 10, 20, 30, 40, 50) or i % 500 in (60, 70) or i % 250 == 85

    def __call__(self, i: int) -> tuple[str, int, float]:
        began = time.monotonic()
        name, status = self._one(i)
        return name, status, time.monotonic() - began

    def _one(self, i: int) -> tuple[str, int]:
        send, k = self.client.send, i % 100
        model = None
        if self.needs_model(i):
            assert self.models, "no model to simulate: the identification run failed"
            model = self.models[i % len(self.models)]
        if k in (0, 50):
            status, reply = send("POST", f"/api/models/{self.models[k // 50 % len(self.models)]}/simulate",
                                 self.largest, body=True)
            if status == 200:
                self.largest_replies.append(len(json.loads(reply)["y"]))
            return "simulate 200,000", status
        if k == 10:
            return "simulate 200,001", send("POST", f"/api/models/{model}/simulate", self.too_many)[0]
        if k == 20:
            return "simulate unknown", send("POST", "/api/models/job-000000000000/simulate", self.largest)[0]
        if k == 30:
            return "preview 200,000 points", send("POST", "/api/signals/preview",
                                                  _j({"type": "degenerated", "max_points": 200_000}))[0]
        if k == 40:
            return "announce 512 MiB", self.client.announce(f"/api/models/{model}/simulate", 512 << 20)
        if i % 500 == 60:  # a long reference designed, then its controller refused
            return "9M-sample run refused", send("POST", "/api/runs",
                                                 _j(_tracking(9_000_000, {"type": "pid", "kp": 0.3, "gain": 1})))[0]
        if i % 500 == 70:
            return "2M-sample preview", send("POST", "/api/signals/preview",
                                             _j({"type": "swept_sine", "params": {"n_samples": 2_000_000 + i}}))[0]
        if i % 250 == 85:
            status, reply = send("POST", "/api/runs", _j(_tracking(600)), body=True)
            if status == 201:
                self.runs.append(json.loads(reply)["id"])
            return "good run", status
        name = self.LIGHT[i % len(self.LIGHT)]
        method, path, data, *kind = {
            "bogus controller": ("POST", "/api/runs", _j(_tracking(600, {"type": "bogus"}))),
            "stage path": ("POST", "/api/runs", _j(_tracking(600, stage=f"../s{i}"))),
            "NaN": ("POST", "/api/runs", _j(_tracking(600)).replace(b'"kp": 0.39', b'"kp": NaN')),
            "undecodable": ("POST", "/api/runs", b"\xff\xfe{" + bytes([i % 256])),
            "bad batch": ("POST", "/api/batches", _j({"name": f"b{i}", "runs": [_tracking(600), {"kind": "x"}]})),
            "simulate 2,000": ("POST", f"/api/models/{model}/simulate", self.small),
            "simulate NaN": ("POST", f"/api/models/{model}/simulate", b'{"u": [1.0, NaN]}'),
            "simulate empty": ("POST", f"/api/models/{model}/simulate", b'{"u": []}'),
            "model": ("GET", f"/api/models/{model}", None),
            "unknown run": ("GET", f"/api/runs/run-{i:012x}", None),
            "run": ("GET", f"/api/runs/{self.run_id}", None),
            "runs": ("GET", "/api/runs", None),
            "stages": ("GET", "/api/stages", None),
            "preview": ("POST", "/api/signals/preview", _j({"type": "swept_sine", "max_points": 500})),
            "wrong method": ("PUT", "/api/runs", _j({})),
            "text/plain": ("POST", "/api/runs", _j(_tracking(600)), "text/plain"),
        }[name]
        return name, send(method, path, data, *kind)[0]


def test_rss_after_ten_thousand_fuzzing_requests_stays_under_the_bound(stack):
    base, pid = stack
    start_rss = _settled_rss_mb(pid)
    start_anon, start_shared = _rss_mb(pid, "RssAnon"), _rss_mb(pid, "RssShmem")
    began = time.monotonic()
    # Real models to simulate, identified on the stage; then good runs that record faster than their
    # log is written, queued behind it: they run while the fuzz goes on.
    status, ident, _ = request(base, "POST", "/api/runs", IDENT_SPEC)
    assert status == 201, ident
    long_runs = []
    for _ in range(2):
        status, run, _ = request(base, "POST", "/api/runs", _tracking(LONG_RUN_SAMPLES))
        assert status == 201, run
        long_runs.append(run["id"])
    identified = wait_for_run(base, ident["id"], 600, poll_s=0.5)
    assert identified["status"] == "succeeded", identified
    identified_s = time.monotonic() - began
    fuzz = Fuzz(Client(base), long_runs[0])
    fuzz.models = [identified["models"]["x"][method] for method in IDENT_SPEC["methods"]]
    with ThreadPoolExecutor(CONNECTIONS) as pool:
        results = list(pool.map(fuzz, range(REQUESTS)))
    fuzzed_s = time.monotonic() - began - identified_s
    statuses: Counter[int] = Counter(status for _, status, _ in results)
    by_kind: dict[str, Counter[int]] = {}
    seconds: Counter[str] = Counter()
    for name, status, took in results:
        by_kind.setdefault(name, Counter())[status] += 1
        seconds[name] += took
    print(f"\n{len(results)} requests in {fuzzed_s:.0f} s (after {identified_s:.0f} s of identification); "
          f"kind: statuses, seconds spent over all connections:")
    for name, counts in sorted(by_kind.items()):
        print(f"  {name}: {dict(counts)} in {seconds[name]:.1f} s")
    assert sum(statuses.values()) == REQUESTS
    assert not [code for code in statuses if code >= 500], by_kind
    assert by_kind["simulate 200,000"] == {200: REQUESTS // 50}, by_kind  # the largest reply, really produced
    assert fuzz.largest_replies == [SIMULATE_MAX] * (REQUESTS // 50)
    assert by_kind["good run"] == {201: REQUESTS // 250}, by_kind
    assert by_kind["simulate 2,000"] == {200: sum(by_kind["simulate 2,000"].values())}, by_kind
    for run_id in long_runs:
        run = wait_for_run(base, run_id, 900, poll_s=0.5)
        assert run["status"] == "succeeded" and run["samples"] >= LONG_RUN_SAMPLES, run
    for run_id in fuzz.runs:
        assert wait_for_run(base, run_id, 300, poll_s=0.5)["status"] == "succeeded"
    end_rss, end_anon, end_shared = _rss_mb(pid), _rss_mb(pid, "RssAnon"), _rss_mb(pid, "RssShmem")
    print(f"backend RSS: {start_rss:.0f} MB after start-up ({start_anon:.0f} MB anonymous, {start_shared:.0f} MB "
          f"shared), {end_rss:.0f} MB ({end_anon:.0f} MB anonymous, {end_shared:.0f} MB shared: Zenoh's "
          f"shared-memory segments) after {sum(statuses.values())} requests ({end_rss / start_rss:.2f}x); "
          f"all in {time.monotonic() - began:.0f} s")
    assert end_rss <= RSS_BOUND * start_rss, (start_rss, end_rss, by_kind)
