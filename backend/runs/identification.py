"""An identification run: play the records on the stage, store them, identify the models.

Each record is played from rest (a simulated stage is reset before each, as the
identification procedure expects; XT section 3), logged as it arrives, stored as a dataset
in the identification service (u = the voltage applied after the stage's clamp, y = the
measured position), then one identification job per method is queued on those datasets.
The models' free-run outputs on the validation record go into the log as predictions.
"""

from __future__ import annotations

import time
from typing import Any

from backend.runs.activity import RunAborted, RunActivity, RunEnded
from backend.runs.plan import identification_records
from backend.runs.presence import wait_for_token
from backend.runs.provenance import log_attachment
from backend.runs.schemas import IdentificationRunCreate
from piezolab.identify.registry import METHODS
from piezolab.identify.procedure import simulate_json
from services.bus import keys
from services.ident.client import IdentClient
from services.ident.messages import DatasetRefs, JobRequest
from services.jobs import TERMINAL
from services.stage.client import StageClient

CHUNK_SAMPLES = 3000  # 0.1 s at 30 kHz per recorded chunk: the live plot's update rate
PLAY_SHARE = 0.3  # of the progress bar: playing; the rest is identifying


IDENT_WAIT_S = 60.0  # an ident service restarted by `piezolab up` is back within this


def execute(activity: RunActivity) -> dict[str, Any]:
    spec = IdentificationRunCreate.model_validate(activity.spec)
    settings = activity.settings
    stage = StageClient(activity.session, spec.stage)
    info = stage.info()
    records = identification_records(spec, info, settings.max_samples)
    fs = info.sample_rate
    total = sum(len(u) for axis in records.values() for u in axis.values())
    activity.open_log(fs, total)
    activity.on_abort(stage.abort)
    ident = IdentClient(activity.session, settings.ident_id)
    # As a tracking run waits for its control service: the ident service may be starting (a stack
    # just up, or one restarted by the supervisor), and a query before its queryables are seen
    # finds nobody. Its liveliness token says when it serves.
    ident_key = keys.service("ident", settings.ident_id, "alive")
    if not wait_for_token(activity.session, ident_key, IDENT_WAIT_S,
                          lambda: activity.waiting(f"waiting for the ident service {settings.ident_id!r}")):
        raise RunEnded(f"the ident service {settings.ident_id!r} is not on the bus (no liveliness token "
                       f"{ident_key} within {IDENT_WAIT_S:.0f} s)")

    datasets: dict[str, dict[str, Any]] = {}
    starts: dict[str, dict[str, int]] = {}
    summaries: dict[str, Any] = {}
    validation_u: dict[str, Any] = {}
    k = 0
    lease = stage.acquire(f"backend:{activity.run_id}").lease
    try:
        for axis, axis_records in records.items():
            datasets[axis], starts[axis] = {}, {}
            for role, commands in axis_records.items():
                activity.check_abort()
                activity.progress(PLAY_SHARE * k / total, f"playing {axis}.{role} ({len(commands)} samples)")
                activity.event("record", f"{axis}.{role} from k={k}")
                offset = k
                recording = stage.playback({axis: commands}, lease=lease, reset=info.simulated,
                                           chunk_samples=CHUNK_SAMPLES,
                                           on_chunk=lambda columns, start: activity.record(columns, offset + start))
                summary = recording.summary
                summaries[f"{axis}.{role}"] = summary.model_dump()
                if summary.aborted:
                    raise RunAborted(f"the stage aborted while playing {axis}.{role}")
                if summary.fault:
                    raise RuntimeError(f"the stage faulted while playing {axis}.{role}: {summary.fault}")
                starts[axis][role] = offset
                if role == "validation":  # what the models are scored on: the voltage after the clamp
                    validation_u[axis] = recording.columns[f"{axis}.applied"]
                k += len(commands)
                dataset = ident.put_dataset(recording.columns[f"{axis}.applied"], recording.columns[f"{axis}.measured"],
                                            fs, name=f"{spec.name or activity.run_id} {axis} {role}",
                                            meta={"run": activity.run_id, "stage": spec.stage, "axis": axis, "role": role,
                                                  "start_k": offset, "plant": info.plant if info.simulated else None})
                activity.store.add_dataset(dataset["id"], name=dataset.get("name", ""), samples=len(commands), fs=fs,
                                           run_id=activity.run_id, axis=axis, role=role)
                datasets[axis][role] = dataset["id"]
    finally:
        stage.release(lease)

    models, metrics = _identify(activity, spec, ident, datasets, plant=info.plant if info.simulated else None)
    _log_predictions(activity, ident, validation_u, starts, models)
    return {"datasets": datasets, "models": models, "metrics": metrics, "summary": summaries,
            "records": {axis: {role: [s, s + len(records[axis][role])] for role, s in roles.items()}
                        for axis, roles in starts.items()}}


def _identify(activity: RunActivity, spec: IdentificationRunCreate, ident: IdentClient,
              datasets: dict[str, dict[str, str]], *,
              plant: str | None) -> tuple[dict[str, dict[str, str]], dict[str, dict[str, Any]]]:
    jobs: dict[tuple[str, str], str] = {}
    for axis, refs in datasets.items():
        extra = [refs[role] for role in sorted(refs) if role.startswith("extra.")]
        for method in spec.methods:
            request = JobRequest(method=method, validation=refs["validation"],
                                 datasets=DatasetRefs(degenerate=refs["degenerate"], sweep=refs["sweep"],
                                                      heldout=refs["heldout"], extra=extra),
                                 # options are the sandwich procedure's (the family, …), which the Hammerstein
                                 # model shares (L1 held at 1); the PI and ARX baselines keep their defaults
                                 options=spec.options if METHODS[method]["options"] else {},
                                 name=f"{spec.name or activity.run_id} {axis} {method}")
            job = ident.submit(request)
            jobs[(axis, method)] = job["job"]
            # Where the model comes from: a tracking run checks it against its own stage and axis.
            activity.store.add_model(job["job"], method, run_id=activity.run_id, axis=axis, name=request.name,
                                     stage=spec.stage, plant=plant)
    activity.on_abort(lambda: [ident.cancel(job) for job in jobs.values()])

    finished: dict[tuple[str, str], dict[str, Any]] = {}
    while len(finished) < len(jobs):
        activity.check_abort()
        done = 0.0
        for key, job_id in jobs.items():
            if key in finished:
                done += 1.0
                continue
            status = ident.status(job_id)
            if status["status"] in TERMINAL:
                finished[key] = status
                done += 1.0
            else:
                done += float(status.get("progress") or 0.0)
        running = [f"{axis}.{method}" for (axis, method) in jobs if (axis, method) not in finished]
        activity.progress(0.3 + 0.7 * done / len(jobs), f"identifying {', '.join(running) or 'done'}")
        time.sleep(0.2)

    failed = {f"{axis}.{method}": status.get("error") or status["status"]
              for (axis, method), status in finished.items() if status["status"] != "succeeded"}
    if failed:
        raise RuntimeError("identification failed: " + "; ".join(f"{name}: {why}" for name, why in failed.items()))
    models: dict[str, dict[str, str]] = {}
    metrics: dict[str, dict[str, Any]] = {}
    for (axis, method), status in finished.items():
        models.setdefault(axis, {})[method] = jobs[(axis, method)]
        activity.store.set_model_ref(jobs[(axis, method)], status["result"]["model_id"])
        metrics.setdefault(axis, {})[method] = (status.get("result") or {}).get("metrics")
    return models, metrics


def _log_predictions(activity: RunActivity, ident: IdentClient, validation_u, starts, models) -> None:
    """Each model's free-run output on the validation record, as /<axis>/prediction/<method>."""
    for axis, by_method in models.items():
        for method, job_id in by_method.items():
            known = activity.store.model(job_id)
            record = ident.model(known["model_ref"])
            activity.log.attach_model(f"{axis}.{method}", log_attachment(job_id, known, record))
            activity.write_prediction(axis, method, simulate_json(record["model"], validation_u[axis]),
                                      start=starts[axis]["validation"])
