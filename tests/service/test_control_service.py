"""The control service over real Zenoh: a tracking run in both placements, errors, the stored record."""

import json
import time
from pathlib import Path

import numpy as np
import pytest

from services.bus.config import open_session
from services.bus import keys, rpc
from services.bus.rpc import RemoteError
from services.control.client import ControlClient
from stack.launch import free_port, running
from stack.settings import Settings
from services.stage.client import list_stages


@pytest.fixture(scope="module")
def stack(tmp_path_factory):
    settings = Settings(zenoh_port=free_port(), data_dir=tmp_path_factory.mktemp("var"), stage_id="ctl1",
                        control_id="ctl")
    with running(settings, ("stage", "stage ctl1 ready"), ("control", "control ctl ready")):
        session = open_session(settings, listen=False, role="backend")  # it submits jobs, as the backend does
        client = ControlClient(session, "ctl")
        deadline = time.monotonic() + 20
        while True:
            try:
                client.runs()
                if "ctl1" in list_stages(session, timeout_s=0.5):
                    break
            except RemoteError:
                pass
            assert time.monotonic() < deadline, "the control service or the stage never answered"
            time.sleep(0.1)
        yield client, settings
        session.close()


def _request(placement):
    return {"stage": "ctl1", "placement": placement, "watchdog_ms": 5000,
            "axes": {"x": {"controller": {"type": "pid", "kp": 0.02, "ki": 0.02},
                           "reference": {"type": "xt_reference", "params": {"n_samples": 900}},
                           "initial_offset_um": 3.0}}}


def test_a_tracking_run_gives_the_same_result_in_both_placements(stack):
    client, settings = stack
    results = {}
    for placement in ("colocated", "remote"):
        job = client.submit(_request(placement))
        done = client.wait(job["job"], timeout_s=300)
        assert done["status"] == "succeeded", done
        results[placement] = done["result"]
    colocated, remote = results["colocated"], results["remote"]
    assert colocated["summary"]["preposition_samples"] > 30
    assert colocated["summary"] == remote["summary"]
    assert colocated["metrics"] == remote["metrics"]
    assert set(colocated["metrics"]["x"]) >= {"max_err_um", "rms_err_um", "settle_ms"}
    a, b = np.load(colocated["record"]), np.load(remote["record"])
    for name in ("x__reference", "x__command", "x__measured"):
        assert a[name].tobytes() == b[name].tobytes(), name
    stored = json.loads(Path(colocated["record"]).with_suffix(".json").read_text())
    assert stored["request"]["placement"] == "colocated" and stored["metrics"] == colocated["metrics"]


def test_the_stored_record_comes_over_the_bus_in_pieces_of_rows(stack):
    """runs/record answers rows start … start + rows - 1; ControlClient.record joins pieces into the whole record."""
    client, _ = stack
    done = client.wait(client.submit(_request("colocated"))["job"], timeout_s=300)
    assert done["status"] == "succeeded", done
    with np.load(done["result"]["record"]) as stored:
        expected = {name.replace("__", "."): stored[name] for name in stored.files}
    n = len(expected["x.command"])
    whole = client.record(done["job"], rows_per_reply=250)
    assert whole.start_index == 0 and whole.n_samples == n and set(whole.columns) == set(expected)
    for name, values in expected.items():
        assert whole.columns[name].tobytes() == values.tobytes(), name
    piece = client.record_rows(done["job"], start=100, rows=50)
    assert piece.start_index == 100 and piece.n_samples == 50 and piece.header["n_samples"] == n
    assert piece.columns["x.measured"].tobytes() == expected["x.measured"][100:150].tobytes()
    assert client.record_rows(done["job"], start=n + 5).n_samples == 0
    with pytest.raises(RemoteError) as refused:  # the service checks the request too
        rpc.call(client.session, keys.service("control", "ctl", "runs/record"), {"job": done["job"], "rows": 0})
    assert refused.value.field == "rows"


def test_bad_requests_are_refused_naming_the_field(stack):
    client, _ = stack
    with pytest.raises(ValueError, match="placement"):
        client.submit({**_request("colocated"), "placement": "sideways"})
    before = len(client.runs())
    # Refused at submission, naming the field, as the backend refuses them (services/control/checks.py):
    bad_reference = _request("colocated")
    bad_reference["axes"]["x"]["reference"]["params"] = {"offset_um": 45.0}  # leaves the stroke
    with pytest.raises(RemoteError) as refused:
        client.submit(bad_reference)
    assert refused.value.code == "invalid" and refused.value.field.startswith("axes.x.reference")
    assert "offset_um" in str(refused.value)
    unknown_axis = _request("colocated")
    unknown_axis["axes"] = {"z": unknown_axis["axes"]["x"]}
    with pytest.raises(RemoteError) as refused:
        client.submit(unknown_axis)
    assert refused.value.code == "invalid" and refused.value.field == "axes.z"
    assert len(client.runs()) == before  # nothing queued


def test_an_imc_built_from_an_identified_model_id(tmp_path):
    """The operator's path: records → ident job → model id → control run with the IMC."""
    import warnings

    from benchmarks.ident import make_records
    from services.ident.client import IdentClient

    warnings.simplefilter("ignore")
    settings = Settings(zenoh_port=free_port(), data_dir=tmp_path, stage_id="imc1", ident_id="idn", control_id="ctn")
    with running(settings, ("stage", "stage imc1 ready"), ("ident", "ident idn ready"), ("control", "control ctn ready")):
        session = open_session(settings, listen=False, role="backend")  # it submits jobs, as the backend does
        try:
            ident, control = IdentClient(session, "idn"), ControlClient(session, "ctn")
            deadline = time.monotonic() + 20
            while "imc1" not in list_stages(session, timeout_s=0.5):
                assert time.monotonic() < deadline
            records = make_records()
            ids = {name: ident.put_dataset(records[name].u, records[name].y, 30000.0, name=name)["id"]
                   for name in ("degenerated", "swept_sine")}
            done = ident.wait(ident.submit({"method": "sandwich", "options": {"family": "bw"},
                                            "datasets": {"degenerate": ids["degenerated"],
                                                         "sweep": ids["swept_sine"]}})["job"], timeout_s=300)
            assert done["status"] == "succeeded", done
            model_id = done["result"]["model_id"]
            run = control.wait(control.submit({
                "stage": "imc1", "axes": {"x": {
                    "controller": {"type": "imc", "model": model_id, "a_f": 0.355, "n": 1, "reference": "auto"},
                    "reference": {"type": "xt_reference", "params": {}}, "initial_offset_um": 3.0}}})["job"],
                timeout_s=300)
            assert run["status"] == "succeeded", run
            metrics = run["result"]["metrics"]["x"]
            assert metrics["max_err_um"] < 0.05 and metrics["settle_ms"] is not None and metrics["settle_ms"] < 3.0
            assert run["result"]["summary"]["preposition_state"] == "settled"
        finally:
            session.close()
