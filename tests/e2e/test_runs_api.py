"""Runs end to end through the real stack (``piezolab up`` on free ports, HTTP and WebSockets over loopback).

The operator's path: an identification run → its models → a tracking run with the
identified sandwich model → metrics → the MCAP log downloaded and read back with every
sample. Then what goes wrong on purpose: bad specs, unknown ids, a busy stage, aborts,
and a restart of the backend with runs in flight.
"""

from __future__ import annotations

import json
import signal
import tempfile
import threading
import time
from pathlib import Path

import pytest
from rest_client import TERMINAL, request
from rest_client import wait_for_run as wait_for
from websockets.sync.client import connect

from piezolab.identify.registry import FAMILY_NAMES
from stack.launch import free_port, start_service, stop_process
from runlog.read import read_run
from stack.settings import Settings

pytestmark = pytest.mark.service

# Short records keep the suite quick: the paper's identification signals, a shorter validation.
IDENT_SPEC = {"kind": "identification", "stage": "xt1", "methods": ["sandwich", "arx"],
              "axes": {"x": {"signals": {"validation": {"type": "xt_validation", "params": {"n_samples": 3000}}}}}}


def call(base, method, path, body=None, *, raw=False, headers=None):
    return request(base, method, path, body, raw=raw, headers=headers)


def tracking_spec(model_id, n_samples=None, **extra):
    params = {"n_samples": n_samples} if n_samples else {}
    return {"kind": "tracking", "stage": "xt1", **extra,
            "axes": {"x": {"controller": {"type": "imc", "model": model_id, "a_f": 0.355, "reference": "auto"},
                           "reference": {"type": "xt_reference", "params": params}, "initial_offset_um": 3.0}}}


def pid_spec(n_samples=1500, **extra):
    return {"kind": "tracking", "stage": "xt1", **extra,
            "axes": {"x": {"controller": {"type": "pid", "kp": 0.39, "ki": 0.12, "kd": 0.31},
                           "reference": {"type": "xt_reference", "params": {"n_samples": n_samples}},
                           "initial_offset_um": 3.0}}}


def assert_error(body, code, field=None):
    assert set(body) == {"error"} and body["error"]["code"] == code, body
    if field is not None:
        assert field in [f["field"] for f in body["error"]["fields"]], body


@pytest.fixture(scope="module")
def stack(tmp_path_factory):
    settings = Settings(data_dir=tmp_path_factory.mktemp("var"), zenoh_port=free_port(), http_port=free_port(),
                        viser_port=free_port(), extra_stages=[])
    process = start_service("up", settings, ready_line="piezolab is up", timeout_s=180)
    try:
        yield settings, f"http://127.0.0.1:{settings.http_port}"
    finally:
        stop_process(process, timeout_s=30)


@pytest.fixture(scope="module")
def identified(stack):
    _, base = stack
    status, body, headers = call(base, "POST", "/api/runs", IDENT_SPEC)
    assert status == 201, body
    assert headers["location"] == f"/api/runs/{body['id']}"
    return wait_for(base, body["id"])


def test_identification_run_records_datasets_and_links_the_models(stack, identified):
    _, base = stack
    run = identified
    assert run["status"] == "succeeded", run["reason"]
    assert set(run["models"]["x"]) == {"sandwich", "arx"}
    assert set(run["datasets"]["x"]) >= {"degenerate", "sweep", "heldout", "validation", "extra.0"}
    # The sandwich beats ARX by far on the validation record with pulses (XT Fig. 7).
    sandwich, arx = run["metrics"]["x"]["sandwich"], run["metrics"]["x"]["arx"]
    assert sandwich["max_err_um"] < 0.05 and arx["max_err_um"] > 20 * sandwich["max_err_um"]
    status, model, _ = call(base, "GET", f"/api/models/{run['models']['x']['sandwich']}")
    assert status == 200 and model["status"] == "ready" and model["method"] == "sandwich"
    assert model["model"]["kind"] if "kind" in model["model"] else model["model"]


def test_identification_log_holds_every_sample_and_the_predictions(stack, identified):
    _, base = stack
    status, data, headers = call(base, "GET", f"/api/runs/{identified['id']}/log", raw=True)
    assert status == 200 and headers["content-type"] == "application/octet-stream"
    log = _read_bytes(data)
    assert log.complete and log.run_id == identified["id"] and log.spec["kind"] == "identification"
    n = identified["samples"]
    assert n > 10_000 and len(log.columns["x.command"]) == n and len(log.columns["x.measured"]) == n
    assert not any(map(_nan, log.columns["x.measured"]))
    assert {"x.sandwich", "x.arx"} <= set(log.models())
    assert "x.prediction/sandwich" in log.columns
    assert [e["state"] for e in log.events][-1] == "succeeded"


def test_tracking_run_with_the_identified_sandwich_model(stack, identified):
    _, base = stack
    model_id = identified["models"]["x"]["sandwich"]
    status, body, _ = call(base, "POST", "/api/runs", tracking_spec(model_id))
    assert status == 201, body
    run = wait_for(base, body["id"])
    assert run["status"] == "succeeded", run["reason"]
    metrics = run["metrics"]["x"]
    assert metrics["max_err_um"] <= 0.05 and metrics["settle_ms"] is not None and metrics["settle_ms"] <= 3.0
    assert run["models"] == {"x": {"sandwich": model_id}}
    status, data, _ = call(base, "GET", f"/api/runs/{run['id']}/log", raw=True)
    log = _read_bytes(data)
    assert log.complete and len(log.columns["x.reference"]) == run["samples"] == run["summary"]["n_samples"]
    assert "x.sandwich" in log.models()
    provenance = log.models()["x.sandwich"]["provenance"]  # the model's origin travels with the log
    assert provenance["id"] == model_id and provenance["stage"] == "xt1" and provenance["axis"] == "x"
    assert provenance["source_run"] == identified["id"] and provenance["method"] == "sandwich"
    status, shown, _ = call(base, "GET", f"/api/runs/{run['id']}/data?max_points=500")
    assert status == 200 and shown["n_samples"] == run["samples"] and len(shown["columns"]["x.measured"]) <= 500
    status, listed, _ = call(base, "GET", "/api/runs?kind=tracking&status=succeeded")
    assert run["id"] in [r["id"] for r in listed["data"]]


def test_a_tracking_run_with_the_imc_filter_tuned_on_its_model(stack, identified):
    """``"a_f": "tuned"``: chosen on the model with the noise and held-out error its identification run
    recorded; the choice and every candidate's score come back in the metrics; an n beside it is a 422."""
    _, base = stack
    model_id = identified["models"]["x"]["sandwich"]
    spec = tracking_spec(model_id, n_samples=3000)
    spec["axes"]["x"]["controller"]["a_f"] = "tuned"
    with_n = json.loads(json.dumps(spec))
    with_n["axes"]["x"]["controller"]["n"] = 2
    status, body, _ = call(base, "POST", "/api/runs", with_n)
    assert status == 422
    assert_error(body, "validation_error", "axes.x.controller.n")
    status, body, _ = call(base, "POST", "/api/runs", spec)
    assert status == 201, body
    run = wait_for(base, body["id"])
    assert run["status"] == "succeeded", run["reason"]
    chosen = run["metrics"]["x"]["imc_filter"]
    assert [chosen["a_f"], chosen["n"]] in [[c["a_f"], c["n"]] for c in chosen["candidates"]]
    assert len(chosen["candidates"]) == 7 and 0.0 < chosen["noise_um"] < 0.05
    best = min(c["worst_max_err_um"] for c in chosen["candidates"])
    assert [c for c in chosen["candidates"] if (c["a_f"], c["n"]) == (chosen["a_f"], chosen["n"])][0][
        "worst_max_err_um"] == best
    assert run["metrics"]["x"]["max_err_um"] < 0.1


def test_models_carry_their_origin_and_filter_by_stage_and_axis(stack, identified):
    _, base = stack
    model_id = identified["models"]["x"]["sandwich"]
    status, model, _ = call(base, "GET", f"/api/models/{model_id}")
    assert status == 200
    assert (model["stage"], model["axis"], model["plant"], model["source_run"]) == ("xt1", "x", "xt-stage", identified["id"])
    assert model["method"] == "sandwich" and model["family"] in FAMILY_NAMES
    assert model["family"] == model["procedure"]["family"]  # the family auto chose, from the model's provenance
    heldout = {name: figures["heldout_max_err_um"] for name, figures in model["families"].items()}
    assert set(heldout) == set(FAMILY_NAMES) and model["family"] == min(heldout, key=heldout.get)
    assert {r["role"] for r in model["records"]} >= {"degenerate", "sweep", "heldout", "validation"}
    assert model["records"][0]["dataset"] == identified["datasets"]["x"]["degenerate"]
    assert model["created"] and identified["created"] <= model["created"] and model["name"].endswith("x sandwich")
    status, arx, _ = call(base, "GET", f"/api/models/{identified['models']['x']['arx']}")
    assert arx["axis"] == "x" and arx["family"] is None
    on_x = call(base, "GET", "/api/models?stage=xt1&axis=x")[1]
    assert model_id in [m["id"] for m in on_x["data"]] and all(m["axis"] == "x" for m in on_x["data"])
    assert on_x["count"] == len(on_x["data"])
    assert model_id not in [m["id"] for m in call(base, "GET", "/api/models?axis=y")[1]["data"]]
    assert call(base, "GET", "/api/models?stage=cc1")[1]["count"] == 0


def test_a_model_of_another_axis_is_refused_unless_the_spec_allows_it(stack, identified):
    _, base = stack
    model_id = identified["models"]["x"]["sandwich"]
    spec = tracking_spec(model_id, n_samples=1500)
    spec["axes"] = {"y": spec["axes"]["x"]}
    status, body, _ = call(base, "POST", "/api/runs", spec)
    assert status == 422
    assert_error(body, "validation_error", "axes.y.controller.model")
    message = body["error"]["fields"][0]["message"]
    assert "axis 'x'" in message and "allow_foreign_model" in message
    status, body, _ = call(base, "POST", "/api/runs", {**spec, "allow_foreign_model": True})
    assert status == 201, body
    run = wait_for(base, body["id"])
    assert run["status"] == "succeeded", run["reason"]
    assert run["spec"]["allow_foreign_model"] is True and run["models"] == {"y": {"sandwich": model_id}}


def test_a_controller_given_the_wrong_kind_of_model_is_refused_before_it_is_queued(stack, identified):
    _, base = stack
    spec = tracking_spec(identified["models"]["x"]["sandwich"], n_samples=1500)
    spec["axes"]["x"]["controller"] = {"type": "compound", "model": identified["models"]["x"]["sandwich"],
                                       "reference": "auto"}
    status, body, _ = call(base, "POST", "/api/runs", spec)
    assert status == 422
    assert_error(body, "validation_error", "axes.x.controller.model")
    assert "second_order" in body["error"]["message"] and "Error:" not in body["error"]["message"]
    # The same answer from the check the console's forms ask while they are edited.
    status, checked, _ = call(base, "POST", "/api/runs/check", spec)
    assert status == 422 and checked == body
    # A PID to be tuned without a model is refused before it is queued (issue 13: every bad request
    # is refused at submission), in a sentence; the Python type stays in the server log.
    untuned = pid_spec()
    untuned["axes"]["x"]["controller"] = {"type": "pid", "tuning": "ziegler_nichols"}
    status, body, _ = call(base, "POST", "/api/runs", untuned)
    assert status == 422, body
    assert "Error:" not in body["error"]["message"], body


def test_live_socket_sends_state_samples_and_the_end(stack):
    _, base = stack
    status, body, _ = call(base, "POST", "/api/runs", pid_spec(n_samples=12_000))
    assert status == 201
    events = []
    with connect(base.replace("http", "ws") + f"/api/runs/{body['id']}/live", open_timeout=10) as socket:
        while True:
            try:
                events.append(json.loads(socket.recv(timeout=120)))
            except Exception:  # the server closes the socket after the terminal state
                break
    assert events[0]["type"] == "state" and events[0]["run"]["id"] == body["id"]
    samples = [e for e in events if e["type"] == "samples"]
    assert samples and all(set(e["columns"]) >= {"x.reference", "x.measured", "x.command", "x.error"} for e in samples)
    assert events[-1]["type"] == "state" and events[-1]["run"]["status"] == "succeeded"
    received = sum(len(e["columns"]["x.measured"]) for e in samples)
    assert 0 < received <= events[-1]["run"]["samples"]


def test_events_socket_sees_every_state_change_of_a_run(stack):
    _, base = stack
    with connect(base.replace("http", "ws") + "/api/events", open_timeout=10) as socket:
        status, body, _ = call(base, "POST", "/api/runs", pid_spec())
        states = []
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline and (not states or states[-1] not in TERMINAL):
            event = json.loads(socket.recv(timeout=120))
            if event["run"]["id"] == body["id"]:
                states.append(event["run"]["status"])
    assert states[0] == "queued" and "running" in states and states[-1] == "succeeded"


def test_runs_on_one_stage_go_first_in_first_out(stack):
    _, base = stack
    ids = [call(base, "POST", "/api/runs", pid_spec(name=f"fifo {i}"))[1]["id"] for i in range(3)]
    runs = [wait_for(base, run_id) for run_id in ids]
    assert all(run["status"] == "succeeded" for run in runs)
    for earlier, later in zip(runs, runs[1:]):
        assert earlier["finished"] <= later["started"]


def test_concurrent_clients_each_get_complete_logs(stack):
    """Issue 5's acceptance in small (bench runs does 20 runs from 4 clients): 3 clients, 2 runs each, at once."""
    _, base = stack
    barrier, accepted = threading.Barrier(3), {}

    def client(number):
        batch = {"name": f"client {number}", "runs": [pid_spec(n_samples=2000, name=f"c{number} r{i}") for i in range(2)]}
        barrier.wait()
        accepted[number] = call(base, "POST", "/api/batches", batch)[1]

    threads = [threading.Thread(target=client, args=(number,)) for number in range(3)]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join()
    runs = [wait_for(base, r["id"]) for body in accepted.values() for r in body["runs"]]
    assert len(runs) == 6 and all(run["status"] == "succeeded" for run in runs)
    for run in runs:
        log = _read_bytes(call(base, "GET", f"/api/runs/{run['id']}/log", raw=True)[1])
        assert log.complete and len(log.columns["x.measured"]) == run["summary"]["n_samples"] == run["samples"]


def test_bad_specs_name_the_field(stack):
    _, base = stack
    status, body, _ = call(base, "POST", "/api/runs", {"kind": "tracking", "stage": "xt1", "axes": {"x": {
        "controller": {"type": "pid"}, "reference": {"type": "xt_reference"}, "initial_offset_um": "far"}}})
    assert status == 422
    assert_error(body, "validation_error", "axes.x.initial_offset_um")
    spec = {**IDENT_SPEC, "axes": {"x": {"signals": {"sweep": {"type": "swept_sine", "params": {"A_m": 30.0}}}}}}
    status, body, _ = call(base, "POST", "/api/runs", spec)
    assert status == 422
    assert_error(body, "validation_error")
    assert body["error"]["fields"][0]["field"].startswith("axes.x.signals.sweep.params")
    assert body["error"]["fields"][0]["limit"] is not None
    status, body, _ = call(base, "POST", "/api/runs", {"kind": "warp", "stage": "xt1"})
    assert status == 422 and body["error"]["fields"]
    status, body, _ = call(base, "POST", "/api/runs", {**pid_spec(), "stage": "nowhere"})
    assert status == 422
    assert_error(body, "validation_error", "stage")
    status, body, _ = call(base, "POST", "/api/runs", tracking_spec("job-doesnotexist"))
    assert status == 422
    assert_error(body, "validation_error", "axes.x.controller.model")
    status, body, _ = call(base, "POST", "/api/runs", b"{not json")
    assert status == 422
    assert_error(body, "validation_error")


def test_unknown_ids_are_404(stack):
    _, base = stack
    for path in ("/api/runs/run-nope", "/api/runs/run-nope/log", "/api/runs/run-nope/data", "/api/batches/b-nope"):
        status, body, _ = call(base, "GET", path)
        assert status == 404, path
        assert_error(body, "not_found")
    status, body, _ = call(base, "POST", "/api/runs/run-nope/abort")
    assert status == 404


def test_busy_stage_queue_false_is_409_and_aborts(stack):
    _, base = stack
    _, first, _ = call(base, "POST", "/api/runs", pid_spec(n_samples=60_000))
    _, queued, _ = call(base, "POST", "/api/runs", pid_spec())
    status, body, _ = call(base, "POST", "/api/runs", pid_spec(queue=False))
    assert status == 409
    assert_error(body, "busy")
    # Abort the queued one before it starts, then the running one.
    status, aborted, _ = call(base, "POST", f"/api/runs/{queued['id']}/abort")
    assert status == 200 and aborted["status"] == "aborted" and aborted["reason"]
    wait_for(base, first["id"], states=("running",) + TERMINAL)
    status, _, _ = call(base, "POST", f"/api/runs/{first['id']}/abort")
    assert status == 200
    run = wait_for(base, first["id"])
    assert run["status"] in ("aborted", "succeeded")  # a 2 s record may finish before the abort lands
    if run["status"] == "aborted":
        assert run["reason"]
    status, body, _ = call(base, "POST", f"/api/runs/{first['id']}/abort")
    assert status == 409
    assert_error(body, "conflict")
    # The stage is free again: a run goes through.
    _, again, _ = call(base, "POST", "/api/runs", pid_spec())
    assert wait_for(base, again["id"])["status"] == "succeeded"


def test_batch_with_run_references(stack):
    _, base = stack
    toml = """
name = "e2e-refs"
[[runs]]
ref = "ident"
kind = "identification"
stage = "xt1"
methods = ["sandwich"]
[runs.axes.x.signals.validation]
type = "xt_validation"
params = { n_samples = 2000 }

[[runs]]
kind = "tracking"
stage = "xt1"
[runs.axes.x]
initial_offset_um = 3.0
reference = { type = "xt_reference", params = { n_samples = 3000 } }
controller = { type = "imc", model = "run:ident/x/sandwich", a_f = 0.355, reference = "auto" }
"""
    status, body, headers = call(base, "POST", "/api/batches", toml.encode(), headers={"Content-Type": "application/toml"})
    assert status == 201, body
    assert [r["ref"] for r in body["runs"]] == ["ident", None]
    runs = [wait_for(base, r["id"]) for r in body["runs"]]
    assert [r["status"] for r in runs] == ["succeeded", "succeeded"], [r["reason"] for r in runs]
    assert runs[1]["models"]["x"]["sandwich"] == runs[0]["models"]["x"]["sandwich"]
    status, batch, _ = call(base, "GET", f"/api/batches/{body['id']}")
    assert batch["status"] == "succeeded" and len(batch["runs"]) == 2
    # A reference to a ref the batch does not have is refused before anything is queued.
    bad = toml.replace('model = "run:ident/', 'model = "run:other/')
    status, error, _ = call(base, "POST", "/api/batches", bad.encode(), headers={"Content-Type": "application/toml"})
    assert status == 422
    assert_error(error, "validation_error", "runs.1.axes.x.controller.model")
    # The x model of the batch's identification named for axis y: refused, naming the way out.
    foreign = toml.replace("[runs.axes.x]\ninitial", "[runs.axes.y]\ninitial")
    status, error, _ = call(base, "POST", "/api/batches", foreign.encode(), headers={"Content-Type": "application/toml"})
    assert status == 422
    assert_error(error, "validation_error", "runs.1.axes.y.controller.model")
    assert "allow_foreign_model" in error["error"]["message"]


@pytest.mark.parametrize("how", ["terminate", "kill"])
def test_restart_keeps_every_record_and_interrupts_what_was_running(tmp_path, how):
    """SIGTERM (a graceful stop) or SIGKILL (a crash) mid-run: after a restart every record
    is there, the run that was running is interrupted, and what its log flushed is readable."""
    settings = Settings(data_dir=tmp_path / "var", zenoh_port=free_port(), http_port=free_port(),
                        viser_port=free_port(), extra_stages=[])
    base = f"http://127.0.0.1:{settings.http_port}"
    stage = start_service("stage", settings, ready_line="stage xt1 ready")
    control = start_service("control", settings, ready_line="control control1 ready")
    try:
        backend = start_service("backend", settings, ready_line="backend ready")
        try:
            _, done, _ = call(base, "POST", "/api/runs", pid_spec())
            first = wait_for(base, done["id"])
            assert first["status"] == "succeeded", first["reason"]
            _, long, _ = call(base, "POST", "/api/runs", pid_spec(n_samples=3_000_000))
            deadline = time.monotonic() + 240
            while call(base, "GET", f"/api/runs/{long['id']}")[1]["samples"] == 0:  # until samples are logged
                assert time.monotonic() < deadline, "the long run never logged a sample"
                time.sleep(0.2)
            time.sleep(1.2)  # and the log has flushed them (it flushes every second)
        finally:
            if how == "kill":
                backend.kill()  # our own child, by its PID
                backend.wait(timeout=30)
            stop_process(backend, timeout_s=30)
        backend = start_service("backend", settings, ready_line="backend ready")
        try:
            status, run, _ = call(base, "GET", f"/api/runs/{long['id']}")
            assert run["status"] == "interrupted" and "backend stopped" in run["reason"]
            assert call(base, "GET", f"/api/runs/{done['id']}")[1]["status"] == "succeeded"
            # What the interrupted run flushed is still there.
            status, data, _ = call(base, "GET", f"/api/runs/{long['id']}/data?max_points=100")
            assert status == 200 and data["n_samples"] > 0
            assert data["complete"] is (how == "terminate")  # a killed writer leaves no footer
        finally:
            stop_process(backend)
    finally:
        stop_process(control)
        stop_process(stage)


def test_sigterm_ends_a_backend_that_has_quiet_sockets_open(tmp_path):
    """An open /api/events socket with nothing to say must not keep a stopping backend alive."""
    settings = Settings(data_dir=tmp_path / "var", zenoh_port=free_port(), http_port=free_port(),
                        viser_port=free_port(), extra_stages=[])
    backend = start_service("backend", settings, ready_line="backend ready")
    try:
        with connect(f"ws://127.0.0.1:{settings.http_port}/api/events", open_timeout=10) as socket:
            backend.terminate()
            # It stops by itself (stop_process below would kill it); uvicorn re-raises the SIGTERM
            # it handled once it has shut down, hence -SIGTERM rather than 0.
            assert backend.wait(timeout=60) in (0, -signal.SIGTERM)
            with pytest.raises(Exception):
                socket.recv(timeout=10)  # and the server closed the socket on its way out
    finally:
        stop_process(backend)


def _read_bytes(data: bytes):
    with tempfile.TemporaryDirectory() as directory:
        path = Path(directory) / "run.mcap"
        path.write_bytes(data)
        return read_run(path)


def _nan(value) -> bool:
    return value != value


REST_MD = Path(__file__).resolve().parents[2] / "docs" / "rest.md"


def documented(anchor: str) -> set[str]:
    """The field names of the first ``{…}`` after ``anchor`` in docs/rest.md (its top level only)."""
    text = REST_MD.read_text()
    start = text.index("{", text.index(anchor) + len(anchor) - 1)
    depth, names, i = 0, set(), start
    while True:
        char = text[i]
        if char in "{[":
            depth += 1
        elif char in "}]":
            depth -= 1
            if depth == 0:
                return names
        elif char == '"' and depth == 1:
            end = text.index('"', i + 1)
            after = text[end + 1:end + 3].lstrip()
            if not after.startswith(":") or text[end + 1:end + 2] == ":":  # a key, not a value ("ok")
                names.add(text[i + 1:end])
            i = end
        i += 1


def test_rest_md_names_every_field_that_runs_models_stages_and_data_return(stack, identified):
    """docs/rest.md is what outside tools read: each reply's fields, checked against real replies."""
    _, base = stack
    run = call(base, "GET", f"/api/runs/{identified['id']}")[1]
    assert set(run) == documented("run = `")
    model = call(base, "GET", f"/api/models/{identified['models']['x']['sandwich']}")[1]
    assert set(model) == documented("model = `")
    assert set(identified["metrics"]["x"]["sandwich"]) == documented('`metrics: {"x": {"sandwich": ')
    assert set(identified["records"]["x"]) >= {"degenerate", "sweep", "heldout", "validation"}
    data = call(base, "GET", f"/api/runs/{identified['id']}/data?max_points=100&decimate=envelope")[1]
    assert set(data) == documented("`GET /api/runs/{id}/data?max_points=2000&start=&end=&decimate=stride&columns=` | `")
    assert data["mode"] == "envelope"
    some = call(base, "GET", f"/api/runs/{identified['id']}/data?max_points=100&columns=x.measured,x.command")[1]
    assert set(some["columns"]) == {"x.measured", "x.command"}
    status, body, _ = call(base, "GET", f"/api/runs/{identified['id']}/data?columns=x.nothing")
    assert status == 422
    assert_error(body, "validation_error", "columns")
    stage = call(base, "GET", "/api/stages/xt1")[1]
    assert set(stage) == documented("stage = `")
    assert set(call(base, "GET", "/api/registry")[1]) == documented("`GET /api/registry` | `")
    checked = call(base, "POST", "/api/runs/check", pid_spec())[1]
    assert set(checked) == documented("`POST /api/runs/check` with the same body → 200 `") and checked["ok"] is True
    # Tracking metrics: the three figures; the pass figures only when the reference is repeated.
    once = wait_for(base, call(base, "POST", "/api/runs", pid_spec(n_samples=1500))[1]["id"])
    twice_spec = pid_spec(n_samples=1500)
    twice_spec["axes"]["x"]["repeat"] = 2
    twice = wait_for(base, call(base, "POST", "/api/runs", twice_spec)[1]["id"])
    base_figures = documented('The result carries\n`metrics: {"x": ')
    assert set(once["metrics"]["x"]) == base_figures
    assert set(twice["metrics"]["x"]) == base_figures | documented("with `\"repeat\"` above 1 also\n`")
    assert twice["metrics"]["x"]["passes"] == 2 and len(twice["metrics"]["x"]["per_pass_max_err_um"]) == 2
