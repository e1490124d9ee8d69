"""``piezolab bench faults``: services killed mid-run on a real stack, and what the run and the stage did.

One ``piezolab up`` stack on free ports. Each case waits for the stack's steady state (every
child up and every spare standing by: a single fault strikes a stack that has recovered
from the last one), starts a tracking run (PID on x; a 1,000,000-sample co-located run, or a
100,000-sample remote one), waits until it is recording, waits a random moment more
(seeded), then sends SIGKILL or SIGTERM to one of the stack's children (control service,
stage, backend) by its PID; the supervisor in ``up`` hands over to its spare (or restarts
it). Measured per case:

* ``run_status``, ``reason``: how the run ended (for a killed backend: as the restarted
  backend marked it);
* ``stage_safe_ms``: from the kill to the stage's ``safe_state`` event (None when the
  stage itself was killed: a simulated stage dies with its plant);
* ``process_exit_ms``: from the kill to the moment the killed process had exited (every
  thread gone, from a pidfd). Its peers can notice it only then, when its sockets close:
  the kernel's teardown of a service process takes ~20 ms on an idle 2-core machine and
  several times that under a run's load, all of it before the stage can react;
* ``samples_recorded``: what the stage recorded of the run (its kept record, or, for a
  killed stage, the last telemetry it published); ``samples_logged``: the rows of the
  run's MCAP log (recovered if torn);
* ``next_run_s``: from the kill to the end of a short run that succeeded afterwards, submitted
  as soon as the stage was safe (again every 0.2 s until one succeeds; the killed run may
  still be completing its log), less ``bench_read_s``: the bench's own read of what the stage
  kept, which has to come before the next run replaces it;
* ``reason_s``: from the kill to the moment the run's message (or its reason, at its end)
  first named the true reason (the one it ended with), as REST showed it (polled every 50 ms);
* ``killed_run_end_s``: from the kill to the killed run's end as the backend announced it
  (its log whole by then), less ``bench_read_s`` (for a killed stage, from the kill alone:
  its run's end comes before that read).

``lost_samples_total`` sums recorded − logged over the cases; ``targets_met`` says which
of ``targets`` the figures meet (``stage_safe_ms`` over the cases whose controller died: the
control service's kills; a killed backend's run is stopped by the control service, which
is reported but not a controller's death). ``stop``: the wall time from
a REST abort (and a header STOP, ``/halt``) to the stage's ``safe_state`` event, co-located
and remote (median of a few).
"""

from __future__ import annotations

import json
import os
import random
import select
import signal
import statistics
import tempfile
import threading
import time
import urllib.error
import urllib.request
from pathlib import Path

from runlog.read import RunLogError, read_run, recover
from services.bus import frames, keys
from services.bus.config import open_session
from services.stage.client import StageClient, list_stages
from stack.launch import free_port, read_state, serving_child, start_service, stop_process
from stack.settings import Settings

KILLS = ("control", "stage", "backend")
PLACEMENTS = ("colocated", "remote")
SIGNALS = (signal.SIGKILL, signal.SIGTERM)
SAMPLES = {"colocated": 1_000_000, "remote": 100_000}
TERMINAL = ("succeeded", "failed", "aborted", "interrupted")
STOP_REPEATS = 3
TARGETS = {"lost_samples_total": 0, "cases": 12, "stage_safe_ms": 100, "next_run_s": 2.0, "stop_ms": 100, "reason_s": 1.0}


def _request(base: str, method: str, path: str, body: dict | None = None, raw: bool = False, timeout_s: float = 30):
    data = json.dumps(body).encode() if body is not None else None
    request = urllib.request.Request(base + path, data=data, method=method, headers={"Content-Type": "application/json"})
    try:
        with urllib.request.urlopen(request, timeout=timeout_s) as response:
            payload = response.read()
    except urllib.error.HTTPError as error:
        raise RuntimeError(f"{method} {path}: {error.code} {error.read().decode(errors='replace')}") from None
    return payload if raw else json.loads(payload)


def _pid_run(placement: str, n_samples: int) -> dict:
    return {"kind": "tracking", "stage": "xt1", "placement": placement,
            "axes": {"x": {"controller": {"type": "pid", "kp": 0.39, "ki": 0.12, "kd": 0.31},
                           "reference": {"type": "xt_reference", "params": {"n_samples": n_samples}}}}}


class _StageWatch:
    """The stage's events and telemetry as they arrive (monotonic time of arrival)."""

    def __init__(self, session) -> None:
        self.events: list[tuple[float, dict]] = []
        self.recorded = 0  # 1 + the last row the stage's telemetry showed
        self._subscribers = [
            session.declare_subscriber(keys.stage("xt1", keys.STAGE_EVENTS), self._on_event),
            session.declare_subscriber(keys.stage("xt1", keys.STAGE_TELEMETRY), self._on_telemetry)]

    def _on_event(self, sample) -> None:
        self.events.append((time.monotonic(), json.loads(sample.payload.to_bytes())))

    def _on_telemetry(self, sample) -> None:
        frame = frames.decode(sample.payload.to_bytes())
        # The rows the frame covers (its header's "rows"; without it, up to its last row shown):
        # its own rows times the decimation overshoot a partial block by up to D - 1.
        step = int(frame.header.get("decimation", 1))
        rows = int(frame.header.get("rows", (frame.n_samples - 1) * step + 1)) if frame.n_samples else 0
        self.recorded = max(self.recorded, frame.start_index + rows)

    def safe_after(self, t0: float, timeout_s: float = 5.0) -> float | None:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            for t, event in list(self.events):
                if t >= t0 and event["event"] == "safe_state":
                    return (t - t0) * 1000.0
            time.sleep(0.005)
        return None

    def close(self) -> None:
        for subscriber in self._subscribers:
            subscriber.undeclare()


class _Stack:
    def __init__(self, settings: Settings) -> None:
        self.settings = settings
        self.base = f"http://127.0.0.1:{settings.http_port}"
        self.up = start_service("up", settings, ready_line="piezolab is up", timeout_s=300)
        self.session = open_session(settings, listen=False)
        self._until(lambda: "xt1" in list_stages(self.session, timeout_s=0.5), 30)
        self.watch = _StageWatch(self.session)

    def child(self, role: str) -> int | None:
        return serving_child(self.settings.data_dir, role)  # the serving process, not its spare

    def run(self, run_id: str) -> dict | None:
        try:
            return _request(self.base, "GET", f"/api/runs/{run_id}", timeout_s=5)
        except (OSError, RuntimeError):
            return None  # the backend is restarting

    def wait_end(self, run_id: str, timeout_s: float = 180.0) -> dict:
        return self._until(lambda: (r := self.run(run_id)) is not None and r["status"] in TERMINAL and r, timeout_s)

    def submit(self, spec: dict) -> dict | None:
        try:
            return _request(self.base, "POST", "/api/runs", spec, timeout_s=10)
        except (OSError, RuntimeError):
            return None

    def spares_ready(self) -> bool:
        """Every child's spare stands by (up.json): the steady state a single fault strikes."""
        children = read_state(self.settings.data_dir)
        return bool(children) and all(child["spare_ready"] for child in children)

    def healthy(self) -> bool:
        try:
            return (self.child("control") is not None and self.child("stage") is not None
                    and (not self.settings.standby or self.spares_ready())
                    and bool(_request(self.base, "GET", "/api/stages", timeout_s=5)["count"])
                    and StageClient(self.session, "xt1", timeout_s=2).status().state == "idle")
        except Exception:  # anything not up yet
            return False

    @staticmethod
    def _until(condition, timeout_s: float):
        deadline = time.monotonic() + timeout_s
        while not (value := condition()):
            if time.monotonic() > deadline:
                raise TimeoutError("the stack did not get there in time")
            time.sleep(0.05)
        return value

    def close(self) -> None:
        self.watch.close()
        self.session.close()
        stop_process(self.up, timeout_s=60)


def _logged(stack: _Stack, run: dict) -> int:
    path = stack.settings.data_dir / "runs" / f"{run['id']}.mcap"
    if not path.exists():
        return 0
    try:
        log = read_run(path)
    except RunLogError:
        log = recover(path)
    return min((len(log.columns[name]) for name in ("x.command", "x.measured") if name in log.columns), default=0)


def _recorded(stack: _Stack, kill: str, job_owner_prefix: str) -> int:
    if kill == "stage":
        return stack.watch.recorded  # the stage died with its record; its telemetry says how far it got
    stage = StageClient(stack.session, "xt1", timeout_s=5)
    stack._until(lambda: stage.status().state == "idle", 600)  # a killed backend: the loop runs to its end
    kept = stage.last_record()
    return kept.n_samples if str(kept.header.get("owner", "")).startswith(job_owner_prefix) else 0


class _ExitWatch:
    """When a process (not ours to wait for: a child of ``up``) has exited, from its pidfd."""

    def __init__(self, pid: int) -> None:
        self._fd = os.pidfd_open(pid)
        self.exited_at: float | None = None
        self._thread = threading.Thread(target=self._wait, daemon=True)
        self._thread.start()

    def _wait(self) -> None:
        poll = select.poll()
        poll.register(self._fd, select.POLLIN)
        if poll.poll(30_000):
            self.exited_at = time.monotonic()

    def ms_after(self, t0: float) -> float | None:
        self._thread.join(timeout=35)
        os.close(self._fd)
        return None if self.exited_at is None else round((self.exited_at - t0) * 1000.0, 1)


class _RunWatch:
    """What the backend says of a run (its message and reason), polled every 50 ms, with the time of each."""

    def __init__(self, stack: _Stack, run_id: str) -> None:
        self.seen: list[tuple[float, str, str]] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._poll, args=(stack, run_id), daemon=True)
        self._thread.start()

    def _poll(self, stack: _Stack, run_id: str) -> None:
        while not self._stop.is_set():
            run = stack.run(run_id)
            if run is not None:
                self.seen.append((time.monotonic(), run.get("message") or "", run.get("reason") or ""))
                if run["status"] in TERMINAL:
                    return
            self._stop.wait(0.05)

    def said_after(self, t0: float, reason: str) -> float | None:
        """Seconds from ``t0`` until the run's message or reason first named ``reason``."""
        self._stop.set()
        self._thread.join(timeout=10)
        return next((round(t - t0, 2) for t, message, said in self.seen if reason and (reason in message or reason in said)),
                    None)


def _case(stack: _Stack, kill: str, placement: str, sig: signal.Signals, rng: random.Random) -> dict:
    stack._until(stack.healthy, 180)
    stack.watch.recorded = 0
    run = stack._until(lambda: stack.submit(_pid_run(placement, SAMPLES[placement])), 60)
    stack._until(lambda: (r := stack.run(run["id"])) is not None and r["samples"] > 0, 120)
    time.sleep(rng.uniform(0.0, 0.5))
    pid = stack.child(kill)
    exit_watch = _ExitWatch(pid)
    run_watch = _RunWatch(stack, run["id"])
    t_kill = time.monotonic()
    os.kill(pid, sig)
    # Watched beside what follows, not before it: a run whose loop ended by itself (a killed
    # backend's, near its end) has no safe ramp, and the wait for one must not delay the next run.
    safe: dict[str, float | None] = {}
    safe_watch = threading.Thread(target=lambda: safe.update(ms=stack.watch.safe_after(t_kill)), daemon=True)
    if kill != "stage":
        safe_watch.start()
    exit_ms = exit_watch.ms_after(t_kill)
    ended = end_s = None
    if kill == "stage":  # it died with its record: its telemetry up to the run's end says how far it got
        ended = stack.wait_end(run["id"])
        end_s = time.monotonic() - t_kill
    # What the stage kept, read before the next run replaces it: the bench's own read, not
    # the stack's time, so it is left out of next_run_s (and reported as bench_read_s).
    read_start = time.monotonic()
    recorded = _recorded(stack, kill, f"control:{stack.settings.control_id}:")
    bench_read_s = time.monotonic() - read_start
    next_s = None
    deadline = time.monotonic() + 180
    while time.monotonic() < deadline:  # an operator's next run, submitted at once (the stage is safe)
        again = stack.submit(_pid_run("colocated", 1500))
        if again is not None and stack.wait_end(again["id"])["status"] == "succeeded":
            next_s = time.monotonic() - t_kill - bench_read_s
            break
        time.sleep(0.2)
    if ended is None:
        ended = stack.wait_end(run["id"])
        end_s = time.monotonic() - t_kill - bench_read_s  # the killed run's end, announced with its log whole
    if kill != "stage":
        safe_watch.join()
    safe_ms = safe.get("ms")
    if kill == "backend":  # the restarted backend completes the torn log from the control service's record
        try:
            stack._until(lambda: (r := stack.run(run["id"])) is not None and r["samples"] >= recorded, 120)
        except TimeoutError:
            pass
    logged = _logged(stack, ended)
    reason_s = run_watch.said_after(t_kill, ended["reason"] or "")
    return {"kill": f"{kill}:{sig.name}", "placement": placement, "run_status": ended["status"],
            "reason": ended["reason"], "stage_safe_ms": None if safe_ms is None else round(safe_ms, 1),
            "process_exit_ms": exit_ms,
            "samples_recorded": recorded, "samples_logged": logged, "next_run_s": None if next_s is None else round(next_s, 2),
            "killed_run_end_s": round(end_s, 2), "reason_s": reason_s,
            "bench_read_s": round(bench_read_s, 2)}


def _stop_ms(stack: _Stack, placement: str, how: str) -> float | None:
    stack._until(stack.healthy, 180)
    run = stack._until(lambda: stack.submit(_pid_run(placement, SAMPLES[placement])), 60)
    stack._until(lambda: (r := stack.run(run["id"])) is not None and r["samples"] > 0, 120)
    t0 = time.monotonic()
    _request(stack.base, "POST", f"/api/runs/{run['id']}/abort" if how == "abort" else "/api/stages/xt1/halt")
    safe = stack.watch.safe_after(t0)
    stack.wait_end(run["id"])
    return safe


def run(settings: Settings) -> dict:
    stack_settings = Settings(data_dir=Path(tempfile.mkdtemp(prefix="piezolab-bench-faults-")), zenoh_port=free_port(),
                              http_port=free_port(), viser_port=free_port(), extra_stages=[], seed=settings.seed)
    rng = random.Random(settings.seed)
    stack = _Stack(stack_settings)
    cases, stop = [], {}
    try:
        for placement in PLACEMENTS:
            for how in ("abort", "halt"):
                figures = [_stop_ms(stack, placement, how) for _ in range(STOP_REPEATS)]
                measured = [f for f in figures if f is not None]
                stop[f"{placement}_{how}_ms"] = round(statistics.median(measured), 1) if measured else None
        for kill in KILLS:
            for placement in PLACEMENTS:
                for sig in SIGNALS:
                    cases.append(_case(stack, kill, placement, sig, rng))
                    print(json.dumps(cases[-1]), flush=True)
    finally:
        stack.close()
    result = {"cases": cases,
              "lost_samples_total": sum(max(0, c["samples_recorded"] - c["samples_logged"]) for c in cases),
              "stop": stop, "targets": TARGETS}
    result["targets_met"] = targets_met(result)
    return result


def targets_met(result: dict) -> dict[str, bool]:
    """Each target of :data:`TARGETS` against the figures (a case without a figure misses it)."""
    cases = result["cases"]
    controller_died = [c for c in cases if c["kill"].startswith("control:")]
    return {
        "lost_samples_total": result["lost_samples_total"] <= TARGETS["lost_samples_total"],
        "cases": len(cases) >= TARGETS["cases"],
        "stage_safe_ms": all(c["stage_safe_ms"] is not None and c["stage_safe_ms"] <= TARGETS["stage_safe_ms"]
                             for c in controller_died),
        "next_run_s": all(c["next_run_s"] is not None and c["next_run_s"] <= TARGETS["next_run_s"] for c in cases),
        "stop_ms": all(v is not None and v <= TARGETS["stop_ms"] for v in result["stop"].values()),
        # The backend marks the run when a service it follows went; a killed backend's run is
        # marked by its successor, at its start.
        "reason_s": all(c.get("reason_s") is not None and c["reason_s"] <= TARGETS["reason_s"]
                        for c in cases if not c["kill"].startswith("backend:")),
    }


def table(result: dict) -> str:
    lines = [f"{'kill':<16} {'placement':<10} {'run':<12} {'safe ms':>8} {'exit ms':>8} {'recorded':>9} {'logged':>9} "
             f"{'next run s':>10} {'end s':>6} {'reason s':>8}"]
    for c in result["cases"]:
        lines.append(f"{c['kill']:<16} {c['placement']:<10} {c['run_status']:<12} {str(c['stage_safe_ms']):>8} "
                     f"{str(c.get('process_exit_ms')):>8} "
                     f"{c['samples_recorded']:>9} {c['samples_logged']:>9} {str(c['next_run_s']):>10} "
                     f"{str(c.get('killed_run_end_s')):>6} {str(c.get('reason_s')):>8}")
    lines.append(f"lost samples in all: {result['lost_samples_total']}   target {TARGETS['lost_samples_total']}")
    lines.append("STOP to safe ramp (ms): " + ", ".join(f"{k} {v}" for k, v in result["stop"].items()))
    if "targets_met" in result:
        lines.append("targets met: " + ", ".join(f"{k} {'yes' if v else 'NO'}" for k, v in result["targets_met"].items()))
    return "\n".join(lines)
