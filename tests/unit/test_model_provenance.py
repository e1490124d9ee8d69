"""A model's origin (backend/runs/provenance.py), the run store's columns for it, and failure
reasons written for a person (backend/runs/manager.py person_reason)."""

import sqlite3

from backend.runs.manager import person_reason
from backend.runs.provenance import ALLOW_FOREIGN, foreign_reason, log_attachment, origin, records_of
from backend.runs.store import RunStore

RECORD = {"method": "sandwich", "name": "r x sandwich",
          "model": {"schema": "piezolab.model/1", "type": "sandwich", "params": {},
                    "fitted_on": {"procedure": {"family": "bw", "selection": {"family": "bw"}}}},
          "report": {"family": "bw", "families": {"bw": {"heldout_max_err_um": 0.01, "heldout_rms_err_um": 0.004,
                                                          "identification_rms_um": 0.003, "model": {"big": 1}},
                                                   "nn": {"heldout_max_err_um": 0.02, "heldout_rms_err_um": 0.008,
                                                          "identification_rms_um": 0.002}}},
          "validation": "ds-v",
          "datasets": {"degenerate": "ds-d", "sweep": "ds-s", "heldout": "ds-h", "extra": ["ds-e0", "ds-e1"]}}
KNOWN = {"id": "job-1", "method": "sandwich", "run_id": "run-1", "axis": "x", "stage": "xt1", "plant": "xt-stage",
         "name": "r x sandwich", "created": 1.0}


def test_origin_joins_the_store_row_and_the_ident_record():
    o = origin(KNOWN, RECORD)
    assert (o["stage"], o["axis"], o["plant"], o["source_run"], o["family"]) == ("xt1", "x", "xt-stage", "run-1", "bw")
    assert o["procedure"]["selection"] == {"family": "bw"}  # whatever the procedure writes is passed through
    assert [r["role"] for r in o["records"]] == ["degenerate", "sweep", "extra.0", "extra.1", "heldout", "validation"]
    assert origin(None, None)["stage"] is None and origin(None, None)["records"] == []
    assert o["families"] == {"bw": {"heldout_max_err_um": 0.01, "heldout_rms_err_um": 0.004, "identification_rms_um": 0.003},
                             "nn": {"heldout_max_err_um": 0.02, "heldout_rms_err_um": 0.008, "identification_rms_um": 0.002}}
    assert origin(KNOWN, {**RECORD, "report": {}})["families"] is None  # an ARX or PI model


def test_records_of_a_baseline_have_only_the_sweep():
    assert records_of({"datasets": {"sweep": "ds-s", "extra": []}}) == [{"role": "sweep", "dataset": "ds-s"}]


def test_a_model_of_another_axis_or_stage_is_foreign_and_the_reason_names_the_way_out():
    assert foreign_reason(KNOWN, "xt1", "x") is None
    why = foreign_reason(KNOWN, "xt1", "y")
    assert "axis 'x'" in why and ALLOW_FOREIGN in why
    why = foreign_reason(KNOWN, "cc1", "x")
    assert "stage 'xt1'" in why and "axis" in why
    assert foreign_reason({"stage": None, "axis": None}, "cc1", "y") is None  # origin unknown (a CSV upload)
    assert foreign_reason(None, "cc1", "y") is None


def test_the_log_attachment_is_the_envelope_plus_its_provenance():
    attached = log_attachment("job-1", KNOWN, RECORD)
    assert {k: attached[k] for k in ("schema", "type", "params", "fitted_on")} == RECORD["model"]
    assert attached["provenance"]["id"] == "job-1" and attached["provenance"]["axis"] == "x"
    assert "procedure" not in attached["provenance"] and "families" not in attached["provenance"]


def test_the_store_keeps_stage_and_plant_and_adds_the_columns_to_an_old_file(tmp_path):
    path = tmp_path / "old.sqlite3"
    db = sqlite3.connect(path)  # the models table as it was before stage and plant
    db.execute("CREATE TABLE models (id TEXT PRIMARY KEY, method TEXT NOT NULL, run_id TEXT, axis TEXT, "
               "name TEXT NOT NULL DEFAULT '', created REAL NOT NULL, model_ref TEXT)")
    db.execute("INSERT INTO models VALUES ('job-old', 'arx', NULL, 'x', '', 1.0, NULL)")
    db.commit()
    db.close()
    store = RunStore(path)
    try:
        assert store.model("job-old")["stage"] is None
        store.add_model("job-new", "sandwich", run_id="run-1", axis="y", stage="xt1", plant="xt-stage")
        assert {k: store.model("job-new")[k] for k in ("stage", "axis", "plant")} == {
            "stage": "xt1", "axis": "y", "plant": "xt-stage"}
    finally:
        store.close()


def test_failure_reasons_lose_the_python_types():
    assert person_reason("RuntimeError: StageError: the stage faulted: NaN on x") == "the stage faulted: NaN on x"
    assert person_reason("identification failed: x.pi: ValueError: bad record") == "identification failed: x.pi: bad record"
    assert person_reason("the stage aborted while playing x.sweep") == "the stage aborted while playing x.sweep"
