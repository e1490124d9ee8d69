"""The identification service over a real Zenoh session: datasets, queued jobs, cancel, models."""

import io
import time

import numpy as np
import pytest

from piezolab.models import model_from_json
from piezolab.plants import make_plant
from piezolab.signals import design
from services.bus.config import open_session
from services.bus.rpc import RemoteError
from services.ident.client import IdentClient
from stack.launch import free_port, running
from stack.settings import Settings


@pytest.fixture(scope="module")
def ident(tmp_path_factory):
    settings = Settings(zenoh_port=free_port(), data_dir=tmp_path_factory.mktemp("var"), ident_id="idt")
    with running(settings, ("ident", "ident idt ready")):
        session = open_session(settings, listen=False, role="backend")  # it submits jobs, as the backend does
        client = IdentClient(session, "idt")
        deadline = time.monotonic() + 20
        while True:
            try:
                client.datasets()
                break
            except RemoteError:
                if time.monotonic() > deadline:
                    raise
                time.sleep(0.1)
        yield client, settings
        session.close()


def _plant_record(signal):
    plant = make_plant("xt-stage", seed=0)
    u = design(signal, {}, 30000.0).samples
    columns = plant.run(np.column_stack([u, u])).columns
    return columns["x.applied"], columns["x.measured"]


def _numpy_csv(u, y) -> bytes:
    buffer = io.StringIO()
    np.savetxt(buffer, np.column_stack([np.arange(len(u)) / 30000.0, u, y]), delimiter=",", header="t,u,y",
               comments="", fmt="%.17g")
    return buffer.getvalue().encode()


def test_a_sandwich_from_foreign_csv_files_through_the_service(ident):
    client, settings = ident
    ids = {}
    for name in ("degenerated", "swept_sine", "xt_validation"):
        u, y = _plant_record(name)
        ids[name] = client.import_file(_numpy_csv(u, y), f"{name}.csv", fs=30000.0)
        assert ids[name]["samples"] == len(u) and ids[name]["fs"] == 30000.0
    job = client.submit({"method": "sandwich", "datasets": {"degenerate": ids["degenerated"]["id"],
                                                            "sweep": ids["swept_sine"]["id"]},
                         "validation": ids["xt_validation"]["id"], "options": {"family": "bw"}})
    assert job["status"] in ("queued", "running", "succeeded")
    done = client.wait(job["job"], timeout_s=300)
    assert done["status"] == "succeeded", done
    record = client.model(done["result"]["model_id"])
    model = model_from_json(record["model"])
    uv, yv = _plant_record("xt_validation")
    assert record["metrics"]["max_err_um"] == pytest.approx(float(np.max(np.abs(yv - model.simulate(uv)))))
    # The paper's records alone (no pulse sweep): still far below every baseline.
    assert record["metrics"]["max_err_um"] < 0.1
    assert record["report"]["family"] == "bw"


def test_an_arx_model_and_its_metrics(ident):
    client, _ = ident
    u, y = _plant_record("swept_sine")
    sweep = client.put_dataset(u, y, 30000.0, name="sweep")
    uv, yv = _plant_record("xt_validation")
    validation = client.put_dataset(uv, yv, 30000.0, name="validation")
    done = client.wait(client.submit({"method": "arx", "datasets": {"sweep": sweep["id"]},
                                      "validation": validation["id"]})["job"], timeout_s=120)
    assert done["status"] == "succeeded", done
    assert client.model(done["result"]["model_id"])["metrics"]["fit_pct"] > 50.0


def test_bad_files_and_requests_get_errors_naming_the_field(ident):
    client, _ = ident
    before = len(client.datasets())
    with pytest.raises(RemoteError, match="'y' is missing") as caught:
        client.import_file(b"u,x\n" + b"1,2\n" * 30, "bad.csv", fs=30000.0)
    assert caught.value.field == "y"
    with pytest.raises(RemoteError, match="fs"):
        client.import_file(b"u,y\n" + b"1,2\n" * 30, "nofs.csv")
    assert len(client.datasets()) == before  # nothing stored
    with pytest.raises(ValueError, match="degenerate"):
        client.submit({"method": "sandwich", "datasets": {"sweep": "ds-000000000000"}})
    with pytest.raises(RemoteError, match="not found") as caught:
        client.submit({"method": "arx", "datasets": {"sweep": "ds-000000000000"}})
    assert caught.value.field == "datasets.sweep"


def test_jobs_queue_in_order_and_a_queued_job_can_be_cancelled(ident):
    client, _ = ident
    u, y = _plant_record("swept_sine")
    sweep = client.put_dataset(u, y, 30000.0)["id"]
    jobs = [client.submit({"method": "pi", "datasets": {"sweep": sweep}}) for _ in range(3)]
    cancelled = client.cancel(jobs[2]["job"])
    assert cancelled["status"] in ("cancelled", "running", "succeeded")
    results = [client.wait(job["job"], timeout_s=300) for job in jobs]
    assert results[0]["status"] == results[1]["status"] == "succeeded"
    assert results[0]["finished"] <= results[1]["started"]  # one at a time, in order
    if cancelled["status"] == "cancelled":
        assert results[2]["status"] == "cancelled" and results[2]["started"] is None
