"""``piezolab bench runs``: 20 tracking runs submitted at once by 4 concurrent REST clients.

Issue 5's acceptance batch: a stack (``piezolab up`` on free ports), one identification run
for the sandwich model, then 4 client threads that each, at the same instant, POST a batch
of 5 tracking runs (sandwich IMC, the XT reference with a 3 µm initial offset). Every run
must succeed and every log must read back complete, with every sample of the run.

Fields (a contract): ``runs``, ``clients``, ``succeeded``, ``logs_complete``, ``wall_s``
(first submission to last run finished), ``runs_per_min``, ``max_err_um`` (worst run).

``pipeline`` (issue 12): one 300,000-sample XY co-located tracking run with every column
(the stage's internal signals too) and per-sample messages in its log, alone on the
stack: ``samples``, ``stage_loop_s`` (the same loop played on the stage directly with a
``StageClient``, its record received but not logged), ``run_wall_s``
(the run's start to its end, the log closed) and ``log_samples_per_s`` = samples /
run_wall_s, the rate the whole path (stage → control service → backend → MCAP) keeps up
with; target ≥ 90,000 (3× real time for two axes at 30 kHz).
"""

from __future__ import annotations

import json
import tempfile
import threading
import time
import urllib.error
import urllib.request
from pathlib import Path

from piezolab.signals import design
from services.bus.config import open_session
from stack.launch import free_port, start_service, stop_process
from runlog.read import read_run
from stack.settings import Settings
from services.stage.client import StageClient, list_stages

CLIENTS = 4
RUNS_PER_CLIENT = 5
TARGETS = {"succeeded": CLIENTS * RUNS_PER_CLIENT, "logs_complete": CLIENTS * RUNS_PER_CLIENT,
           "log_samples_per_s": 90_000}
PIPELINE_SAMPLES = 300_000
IDENTIFICATION = {"kind": "identification", "stage": "xt1", "methods": ["sandwich"], "axes": {"x": {}}}


def _request(base: str, method: str, path: str, body: dict | None = None, raw: bool = False):
    data = json.dumps(body).encode() if body is not None else None
    request = urllib.request.Request(base + path, data=data, method=method, headers={"Content-Type": "application/json"})
    try:
        with urllib.request.urlopen(request, timeout=120) as response:
            payload = response.read()
    except urllib.error.HTTPError as error:
        raise RuntimeError(f"{method} {path}: {error.code} {error.read().decode(errors='replace')}") from None
    return payload if raw else json.loads(payload)


def _wait(base: str, run_id: str, timeout_s: float = 1800.0) -> dict:
    deadline = time.monotonic() + timeout_s
    while True:
        run = _request(base, "GET", f"/api/runs/{run_id}")
        if run["status"] in ("succeeded", "failed", "aborted", "interrupted") or time.monotonic() > deadline:
            return run
        time.sleep(0.25)


def _tracking(model_id: str, client: int, i: int) -> dict:
    return {"kind": "tracking", "stage": "xt1", "name": f"client {client} run {i}",
            "axes": {"x": {"controller": {"type": "imc", "model": model_id, "a_f": 0.355, "reference": "auto"},
                           "reference": {"type": "xt_reference"}, "initial_offset_um": 3.0}}}


def _log_complete(base: str, run: dict) -> bool:
    data = _request(base, "GET", f"/api/runs/{run['id']}/log", raw=True)
    with tempfile.TemporaryDirectory() as directory:
        path = Path(directory) / "run.mcap"
        path.write_bytes(data)
        log = read_run(path)
    n = run["summary"]["n_samples"]
    return (log.complete and log.run_id == run["id"]
            and all(len(log.columns[f"x.{signal}"]) == n for signal in ("command", "measured", "reference"))
            and [event["state"] for event in log.events][-1] == "succeeded")


def _pipeline_run() -> dict:
    axis = {"controller": {"type": "pid", "kp": 0.39, "ki": 0.12, "kd": 0.31},
            "reference": {"type": "xt_reference", "params": {"n_samples": PIPELINE_SAMPLES}}}
    return {"kind": "tracking", "stage": "xt1", "name": "bench runs pipeline", "placement": "colocated",
            "axes": {"x": axis, "y": axis}}


def _stage_loop_s(stack_settings: Settings) -> float:
    """The pipeline run's loop played on the stack's stage directly (no control service, no log)."""
    spec = _pipeline_run()["axes"]
    reference = design("xt_reference", {"n_samples": PIPELINE_SAMPLES}, 30_000.0).samples
    session = open_session(stack_settings, listen=False)
    try:
        deadline = time.monotonic() + 20
        while "xt1" not in list_stages(session, timeout_s=0.5) and time.monotonic() < deadline:
            pass
        stage = StageClient(session, "xt1")
        start = time.perf_counter()
        stage.run_colocated({axis: spec[axis]["controller"] for axis in spec}, {axis: reference for axis in spec},
                            reset=True)
        return time.perf_counter() - start
    finally:
        session.close()


def _pipeline(base: str, stack_settings: Settings) -> dict:
    """One long XY run alone on the stack: how fast its record gets from the stage into the log."""
    run = _wait(base, _request(base, "POST", "/api/runs", _pipeline_run())["id"])
    if run["status"] != "succeeded":
        return {"samples": 0, "failure": f"{run['status']}: {run['reason']}"}
    wall_s = run["finished"] - run["started"]
    samples = run["summary"]["n_samples"]
    return {"samples": samples, "stage_loop_s": round(_stage_loop_s(stack_settings), 3),
            "run_wall_s": round(wall_s, 3), "log_samples_per_s": round(samples / wall_s),
            "logged_samples": run["samples"], "log_complete": _log_complete(base, run)}


def run(settings: Settings) -> dict:
    stack_settings = Settings(data_dir=Path(tempfile.mkdtemp(prefix="piezolab-bench-runs-")), zenoh_port=free_port(),
                              http_port=free_port(), viser_port=free_port(), extra_stages=[], seed=settings.seed)
    base = f"http://127.0.0.1:{stack_settings.http_port}"
    stack = start_service("up", stack_settings, ready_line="piezolab is up", timeout_s=300)
    try:
        identified = _wait(base, _request(base, "POST", "/api/runs", IDENTIFICATION)["id"])
        assert identified["status"] == "succeeded", identified["reason"]
        model_id = identified["models"]["x"]["sandwich"]
        barrier = threading.Barrier(CLIENTS)
        accepted: dict[int, list[str]] = {}
        errors: list[str] = []

        def client(number: int) -> None:
            batch = {"name": f"bench runs client {number}",
                     "runs": [_tracking(model_id, number, i) for i in range(RUNS_PER_CLIENT)]}
            barrier.wait()
            try:
                accepted[number] = [r["id"] for r in _request(base, "POST", "/api/batches", batch)["runs"]]
            except Exception as error:  # reported in the result, not hidden
                errors.append(f"client {number}: {error}")

        threads = [threading.Thread(target=client, args=(number,)) for number in range(CLIENTS)]
        start = time.perf_counter()
        for thread in threads:
            thread.start()
        for thread in threads:
            thread.join()
        runs = [_wait(base, run_id) for ids in accepted.values() for run_id in ids]
        wall_s = time.perf_counter() - start
        succeeded = [r for r in runs if r["status"] == "succeeded"]
        complete = sum(_log_complete(base, r) for r in succeeded)
        pipeline = _pipeline(base, stack_settings)
    finally:
        stop_process(stack, timeout_s=30)
    return {
        "runs": CLIENTS * RUNS_PER_CLIENT, "clients": CLIENTS, "succeeded": len(succeeded), "logs_complete": complete,
        "wall_s": round(wall_s, 2), "runs_per_min": round(60 * len(runs) / wall_s, 1) if runs else 0.0,
        "max_err_um": max((r["metrics"]["x"]["max_err_um"] for r in succeeded), default=None),
        "failures": [f"{r['id']}: {r['status']} {r['reason']}" for r in runs if r["status"] != "succeeded"] + errors,
        "pipeline": pipeline,
        "targets": TARGETS,
    }


def table(result: dict) -> str:
    return "\n".join([
        f"runs submitted      {result['runs']} by {result['clients']} concurrent clients",
        f"succeeded           {result['succeeded']:>4}   target {TARGETS['succeeded']}",
        f"logs complete       {result['logs_complete']:>4}   target {TARGETS['logs_complete']}",
        f"wall time           {result['wall_s']:>7.1f} s   ({result['runs_per_min']} runs/min)",
        f"worst max error     {result['max_err_um']} µm",
        f"pipeline            {result['pipeline'].get('samples')} samples XY: stage loop "
        f"{result['pipeline'].get('stage_loop_s')} s, run {result['pipeline'].get('run_wall_s')} s, "
        f"{result['pipeline'].get('log_samples_per_s')} samples/s logged   target {TARGETS['log_samples_per_s']}",
    ] + [f"  failed: {failure}" for failure in result["failures"]])
