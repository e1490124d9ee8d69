"""Chen & Chen's compound experiment as runs on the real stack (``piezolab up`` on free ports, its cc1 stage).

The batch of experiments/cc2020-compound.toml, made small (shorter records and reference):
the second_order model identified on cc1, the compound controller built from it with the
reference repeated, its twin without u3, and Theorem 1's certificate in each run's metrics.
"""

from __future__ import annotations

import copy
import json
import time
import urllib.error
import urllib.request
from pathlib import Path

import pytest

from experiments.specs import load_batch
from stack.launch import free_port, start_service, stop_process
from stack.settings import Settings

pytestmark = pytest.mark.service

SPEC = Path(__file__).resolve().parents[2] / "experiments" / "cc2020-compound.toml"
TERMINAL = ("succeeded", "failed", "aborted", "interrupted")
PASS = 1500  # samples of the XT reference per pass (50 ms), played twice
CERTIFICATE_FIELDS = {"gamma", "eta", "epsilon", "bound", "informative", "inside_bound", "units"}


def call(base, method, path, body=None):
    request = urllib.request.Request(base + path, data=None if body is None else json.dumps(body).encode(),
                                     method=method, headers={"Content-Type": "application/json"})
    try:
        with urllib.request.urlopen(request, timeout=60) as response:
            return response.status, json.loads(response.read())
    except urllib.error.HTTPError as error:
        return error.code, json.loads(error.read())


def wait_for(base, run_id, timeout_s=300.0):
    deadline = time.monotonic() + timeout_s
    while True:
        status, run = call(base, "GET", f"/api/runs/{run_id}")
        assert status == 200, run
        if run["status"] in TERMINAL:
            return run
        assert time.monotonic() < deadline, f"run {run_id} still {run['status']} after {timeout_s} s"
        time.sleep(0.3)


def small_batch() -> dict:
    """The paper batch with 0.3 s identification records and a 50 ms reference played twice."""
    batch = copy.deepcopy(load_batch(SPEC))
    batch["name"] = "e2e-cc2020-compound"
    ident, *tracking = batch["runs"]
    for role in ("sweep", "validation"):
        ident["axes"]["x"]["signals"][role]["params"]["n_samples"] = 9000
    for run in tracking:
        run["axes"]["x"]["reference"]["params"]["n_samples"] = PASS
        run["axes"]["x"]["repeat"] = 2
    return batch


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    settings = Settings(data_dir=tmp_path_factory.mktemp("var"), zenoh_port=free_port(), http_port=free_port(),
                        viser_port=free_port(), extra_stages=["cc1:cc-actuator"])
    process = start_service("up", settings, ready_line="piezolab is up", timeout_s=180)
    try:
        base = f"http://127.0.0.1:{settings.http_port}"
        deadline = time.monotonic() + 60
        while not (call(base, "GET", "/api/stages/cc1")[1].get("online")):
            assert time.monotonic() < deadline, "stage cc1 never came online"
            time.sleep(0.3)
        status, body = call(base, "POST", "/api/batches", small_batch())
        assert status == 201, body
        assert [r["ref"] for r in body["runs"]] == ["ident", "compound", "compound_no_rbf"]
        finished = {r["ref"]: wait_for(base, r["id"]) for r in body["runs"]}
        yield base, finished
    finally:
        stop_process(process, timeout_s=30)


def test_every_run_of_the_batch_succeeds(runs):
    _, finished = runs
    assert {ref: run["status"] for ref, run in finished.items()} == dict.fromkeys(finished, "succeeded"), \
        {ref: run["reason"] for ref, run in finished.items()}


def test_the_identification_run_on_cc1_produces_a_second_order_model(runs):
    base, finished = runs
    ident = finished["ident"]
    model_id = ident["models"]["x"]["second_order"]
    status, model = call(base, "GET", f"/api/models/{model_id}")
    assert status == 200 and model["status"] == "ready" and model["method"] == "second_order"
    envelope = model["model"]
    assert envelope["schema"] == "piezolab.model/1" and envelope["type"] == "second_order"
    params = envelope["params"]
    # recorded on the actuator with friction: k/T close to PLANT.md's 2e5, c/T and m/T biased
    # (piezolab/identify/continuous.py), and all three positive
    assert params["k_over_T"] == pytest.approx(2.0e5, rel=0.01)
    assert params["c_over_T"] > 0 and params["m_over_T"] > 0
    # free run on the seed-1 multisine: ~0.7 µm RMS (its max error, ~9.5 µm, is at the 0 → 5 V step
    # the record starts with, where the LuGre stiction holds the actuator back)
    assert ident["metrics"]["x"]["second_order"]["rms_err_um"] < 1.0
    # The slow record shows the friction's transition length, which the model carries for the
    # compound runs' Dahl inputs (they could not be built without it).
    assert params["friction_length_um"] > 0


def test_the_compound_runs_carry_the_certificate_and_score_the_last_pass(runs):
    _, finished = runs
    model_id = finished["ident"]["models"]["x"]["second_order"]
    for ref in ("compound", "compound_no_rbf"):
        run = finished[ref]
        assert run["models"]["x"]["second_order"] == model_id
        metrics = run["metrics"]["x"]
        assert metrics["passes"] == 2 and len(metrics["per_pass_max_err_um"]) == 2
        assert metrics["per_pass_max_err_um"][-1] == metrics["max_err_um"]
        certificate = metrics["certificate"]
        assert set(certificate) >= CERTIFICATE_FIELDS, ref
        assert certificate["gamma"] > 0 and certificate["eta"] > 0 and certificate["epsilon"] > 0
        assert isinstance(certificate["informative"], bool) and isinstance(certificate["inside_bound"], bool)
        assert certificate["replay_max_diff_v"] == 0.0  # the certificate is of this run's controller
    assert "u3 off" in finished["compound_no_rbf"]["metrics"]["x"]["certificate"]["epsilon_source"]
    assert finished["compound"]["samples"] == 2 * PASS
