"""The run manager: checks run specs, queues them per stage, runs them, answers for them.

One FIFO queue and one worker thread per stage (hardware is exclusive; DESIGN.md "Runs");
stages run in parallel. Each run goes on a thread of its own, and holds its stage's lane
until it needs the stage no more: its end, or earlier when all it has left is to complete
its log (``RunActivity.release_stage``, after its controller died). Every state change is written to the store first, then published
to the watchers (``subscribe``), so what a watcher sees is always in the store.

States: queued → running → succeeded | failed | aborted | interrupted (store.py sets
``interrupted`` at start-up for runs that were running when the backend stopped).
"""

from __future__ import annotations

import logging
import re
import secrets
import threading
import time
from collections import deque
from typing import Any, Callable

import zenoh
from pydantic import TypeAdapter, ValidationError

from backend.config import BackendSettings
from backend.errors import ApiError, Busy, FieldErrorBody, NotFound, remote_error
from backend.registry import wrong_model_kind
from backend.runs import identification, tracking
from backend.runs.activity import RunAborted, RunActivity, RunEnded
from backend.runs.controller_check import check_controllers
from backend.runs.events import EventHub
from backend.runs.plan import identification_records, invalid, tracking_references
from backend.runs.provenance import ALLOW_FOREIGN, foreign_reason
from backend.runs.schemas import (TERMINAL_STATUSES, BatchCreate, IdentificationRunCreate, RunCreate, RunPublic,
                                  TrackingRunCreate)
from backend.runs.store import INTERRUPTED_REASON, RunStore
from services.bus.rpc import RemoteError
from services.ident.client import IdentClient
from services.stage.client import StageClient

log = logging.getLogger(__name__)
EXECUTORS: dict[str, Callable[[RunActivity], dict[str, Any]]] = {
    "identification": identification.execute, "tracking": tracking.execute}
_RUN_SPEC = TypeAdapter(RunCreate)


def validation_error(error: ValidationError, prefix: str = "") -> ApiError:
    """A pydantic error as the API's 422, with the body's field paths (``axes.x.reference.type``)."""
    fields = []
    for item in error.errors():
        path = ".".join(str(part) for part in item["loc"] if part not in ("identification", "tracking"))
        fields.append(FieldErrorBody(field=prefix + (path or "body"), message=item["msg"]))
    return ApiError(422, "validation_error", "; ".join(f"{f.field}: {f.message}" for f in fields), fields)


class RunManager:
    def __init__(self, session: zenoh.Session, settings: BackendSettings, store: RunStore, hub: EventHub | None = None) -> None:
        self.session, self.settings, self.store = session, settings, store
        self.hub = hub or EventHub()
        self._lock = threading.Condition()
        self._queues: dict[str, deque[str]] = {}
        self._workers: dict[str, threading.Thread] = {}
        self._active: dict[str, RunActivity] = {}
        self._runners: dict[str, threading.Thread] = {}  # a thread per run until its end (its log whole)
        self._stopping = False
        for run in store.runs(status="queued", oldest_first=True):  # queued before a restart: still queued
            self._enqueue(run["stage"], run["id"])

    # -- the interface of the REST routes and the viser panels ----------------------------
    def submit(self, spec: dict[str, Any], *, batch: str | None = None, check_models: bool = True) -> dict[str, Any]:
        """Check ``spec`` (422 naming the field), queue it on its stage; the run's public dict."""
        parsed = self.check(spec, check_models=check_models)
        if not parsed.queue and self.stage_busy(parsed.stage):
            raise Busy(f"stage {parsed.stage!r} is busy (running {self.running_on(parsed.stage) or 'a lease of another client'})")
        run = {"id": "run-" + secrets.token_hex(6), "kind": parsed.kind, "stage": parsed.stage, "name": parsed.name,
               "status": "queued", "spec": parsed.model_dump(mode="json", exclude={"queue"}), "batch": batch,
               "ref": parsed.ref, "created": time.time(), "message": "queued"}
        self.store.add_run(run)
        self._enqueue(parsed.stage, run["id"])
        public = self.get(run["id"])
        self.hub.publish({"type": "state", "run": public})
        return public

    def submit_batch(self, body: dict[str, Any]) -> dict[str, Any]:
        """Check every run of a batch first (nothing is queued if one is wrong), then queue them in order."""
        try:
            batch = BatchCreate.model_validate(body)
        except ValidationError as error:
            raise validation_error(error) from None
        refs: set[str] = set()
        specs = body["runs"]  # as given (validated above): the manager checks and stores JSON
        for i, spec in enumerate(specs):
            try:
                parsed = self.check(spec, check_models=True, batch_refs=refs)
            except ApiError as error:
                for field in error.fields:
                    field.field = f"runs.{i}.{field.field}"
                error.message = f"runs.{i}: {error.message}"
                raise
            if parsed.ref:
                if parsed.ref in refs:
                    raise invalid(f"runs.{i}.ref", f"{parsed.ref!r} names an earlier run of this batch already")
                refs.add(parsed.ref)
        batch_id = "batch-" + secrets.token_hex(6)
        self.store.add_batch(batch_id, batch.name, batch.description)
        runs = [self.submit(spec, batch=batch_id, check_models=False) for spec in specs]
        return {"id": batch_id, "name": batch.name, "runs": [{"id": r["id"], "status": r["status"], "ref": r["ref"]}
                                                            for r in runs]}

    def get(self, run_id: str) -> dict[str, Any]:
        run = self.store.run(run_id)
        if run is None:
            raise NotFound(f"run {run_id!r} not found")
        return public_run(run)

    def list(self, *, status: str | None = None, kind: str | None = None, stage: str | None = None,
             batch: str | None = None) -> list[dict[str, Any]]:
        return [public_run(run) for run in self.store.runs(status=status, kind=kind, stage=stage, batch=batch)]

    def abort(self, run_id: str) -> dict[str, Any]:
        with self._lock:
            run = self.store.run(run_id)
            if run is None:
                raise NotFound(f"run {run_id!r} not found")
            if run["status"] in TERMINAL_STATUSES:
                raise ApiError(409, "conflict", f"run {run_id!r} has already ended ({run['status']}); nothing to abort")
            queue = self._queues.get(run["stage"])
            if run["status"] == "queued" and queue is not None and run_id in queue:
                queue.remove(run_id)
                self.store.update_run(run_id, status="aborted", reason="aborted before it started", finished=time.time(),
                                      message="aborted")
                public = self.get(run_id)
                self.hub.publish({"type": "state", "run": public})
                return public
            activity = self._active.get(run_id)
        if activity is not None:
            # The message first: the abort may end the run at once, and its end writes the last word.
            self.store.update_run(run_id, message="abort requested")
            activity.request_abort()
        return self.get(run_id)

    def halt(self, stage: str) -> str | None:
        """STOP (Bluesky's halt): the stage goes to its safe state now; the run on it ends ``aborted``.

        The stage is told directly (it stops whatever runs on it, also an operation of
        another client, and ramps to its safe state); the run of this backend running on it,
        if any, is aborted with the reason ``halted``. Returns that run's id.
        """
        run_id = self.running_on(stage)
        with self._lock:
            activity = self._active.get(run_id) if run_id else None
        StageClient(self.session, stage, timeout_s=2.0).abort(safe=True)  # first: the stage's safety waits for no one
        if activity is not None:
            self.store.update_run(run_id, message="halted")  # before the abort, which may end the run at once
            activity.request_abort("halted: STOP pressed; the stage went to its safe state")
        return run_id

    def subscribe(self, callback: Callable[[dict[str, Any]], None]) -> Callable[[], None]:
        return self.hub.subscribe(callback)

    def running_on(self, stage: str) -> str | None:
        with self._lock:
            return next((run_id for run_id, a in self._active.items()
                         if a.spec["stage"] == stage and not a.stage_released.is_set()), None)

    def queued_on(self, stage: str) -> list[str]:
        with self._lock:
            return list(self._queues.get(stage, ()))

    def stage_busy(self, stage: str) -> bool:
        if self.running_on(stage) or self.queued_on(stage):
            return True
        try:
            status = StageClient(self.session, stage, timeout_s=2.0).status()
        except RemoteError:
            return False
        return status.state == "running" or status.owner is not None

    def close(self, timeout_s: float = 10.0) -> None:
        """Stop taking runs; stop the running ones (they end ``interrupted``, as after a crash).

        As after a crash, they are left ``running`` in the store with their logs closed where
        they got to: the next start marks them and completes their logs from the control
        service's records (recovery.py), so that stopping does not wait for that writing."""
        with self._lock:
            self._stopping = True
            active = list(self._active.values())
            self._lock.notify_all()
        for activity in active:
            activity.interrupting = True  # its log is completed by the next start (recovery.py), not now
            activity.request_abort()
        deadline = time.monotonic() + timeout_s
        with self._lock:
            threads = list(self._workers.values()) + list(self._runners.values())
        for thread in threads:
            thread.join(timeout=max(0.0, deadline - time.monotonic()))

    # -- checking ---------------------------------------------------------------------------
    def check(self, spec: dict[str, Any], *, check_models: bool = True,
              batch_refs: set[str] | None = None) -> IdentificationRunCreate | TrackingRunCreate:
        if not isinstance(spec, dict):
            raise invalid("body", "a run spec is a JSON object")
        try:
            parsed = _RUN_SPEC.validate_python(spec)
        except ValidationError as error:
            raise validation_error(error) from None
        try:
            info = StageClient(self.session, parsed.stage, timeout_s=3.0).info()
        except RemoteError as error:
            if error.code == "not_found":
                raise invalid("stage", f"no stage {parsed.stage!r} answered on the bus") from None
            raise remote_error(error) from None
        if isinstance(parsed, IdentificationRunCreate):
            if "playback" not in info.capabilities:
                raise invalid("stage", f"stage {parsed.stage!r} cannot play waveforms (its capabilities: "
                              f"{info.capabilities})")
            identification_records(parsed, info, self.settings.max_samples)
        else:
            references = tracking_references(parsed, info, self.settings.max_samples)
            check_controllers(parsed, info, references, self._model_lookup(parsed, batch_refs, check_models))
        return parsed

    def _model_lookup(self, spec: TrackingRunCreate, batch_refs: set[str] | None, check_models: bool):
        """model id -> its JSON when ready (None while it is not, or unchecked); 422 for one that is not usable:
        unknown, failed, of another stage or axis (unless the spec allows it), or of the wrong kind."""
        ident = None

        def model_json(model: str, field: str) -> dict[str, Any] | None:
            nonlocal ident
            if not check_models:
                return None
            axis, key = field.split(".")[1], field.rsplit(".", 1)[1]  # axes.<axis>.controller.<key>
            if model.startswith(tracking.RUN_REF):
                parts = model[len(tracking.RUN_REF):].split("/")
                if batch_refs is None or parts[0] not in batch_refs:
                    raise invalid(field, f"{model!r}: run references work inside a batch, to an earlier run's ref")
                if len(parts) == 3 and parts[1] != axis and not spec.allow_foreign_model:
                    raise invalid(field, f"{model!r}: the model of axis {parts[1]!r} for axis {axis!r}; name axis "
                                  f"{axis!r}'s model, or set \"{ALLOW_FOREIGN}\": true to use it anyway")
                return None
            ident = ident or IdentClient(self.session, self.settings.ident_id, timeout_s=5.0)
            known = self.store.model(model)
            stored = None
            if known and known["model_ref"]:
                # The ident service's stored model outlives its restarts (its jobs do not): check that one.
                try:
                    stored = ident.model(known["model_ref"])
                except RemoteError as error:
                    if error.code != "not_found":
                        raise remote_error(error) from None
            if stored is None:
                try:
                    status = ident.status(model)
                except RemoteError as error:
                    if error.code in ("not_found", "invalid") and error.field:
                        raise invalid(field, f"no model {model!r}") from None
                    raise remote_error(error) from None
                if status["status"] in ("failed", "cancelled"):
                    raise invalid(field, f"model {model!r} is {status['status']}; it has no model to control with")
            why = None if spec.allow_foreign_model else foreign_reason(known, spec.stage, axis)
            if why:
                raise invalid(field, f"model {model!r} {why}")
            controller_type = spec.axes[axis].controller.get("type")
            why = wrong_model_kind(controller_type, (known or {}).get("method")) if key == "model" else None
            if why:
                raise invalid(field, f"model {model!r} {why}")
            if stored is not None:
                return stored["model"]
            if status["status"] != "succeeded":
                return None
            try:
                return ident.model_of(model)["model"]
            except RemoteError as error:
                raise remote_error(error) from None

        return model_json

    # -- running ------------------------------------------------------------------------------
    def _enqueue(self, stage: str, run_id: str) -> None:
        with self._lock:
            self._queues.setdefault(stage, deque()).append(run_id)
            if stage not in self._workers or not self._workers[stage].is_alive():
                worker = threading.Thread(target=self._work, args=(stage,), name=f"runs-{stage}", daemon=True)
                self._workers[stage] = worker
                worker.start()
            self._lock.notify_all()

    def _work(self, stage: str) -> None:
        while True:
            with self._lock:
                while not self._stopping and not self._queues[stage]:
                    self._lock.wait()
                if self._stopping:
                    return
                run_id = self._queues[stage].popleft()
                run = self.store.run(run_id)
                activity = RunActivity(run, session=self.session, settings=self.settings, store=self.store,
                                       hub=self.hub, publish_state=lambda run_id=run_id: self._publish(run_id))
                self._active[run_id] = activity
                runner = threading.Thread(target=self._run, args=(run, activity), name=f"run-{run_id}", daemon=True)
                self._runners[run_id] = runner
            runner.start()
            # The lane is the stage's: the next run starts when this one needs the stage no
            # more, at its end or when it has only its log to complete (RunActivity.release_stage).
            activity.stage_released.wait()

    def _run(self, run: dict[str, Any], activity: RunActivity) -> None:
        try:
            self._execute(run, activity)
        except Exception:  # the lane must outlive any run
            log.exception("run %s crashed its runner", run["id"])
        finally:
            with self._lock:
                self._active.pop(run["id"], None)
                self._runners.pop(run["id"], None)
            activity.stage_released.set()

    def _publish(self, run_id: str) -> None:
        self.hub.publish({"type": "state", "run": self.get(run_id)})

    def _execute(self, run: dict[str, Any], activity: RunActivity) -> None:
        run_id = run["id"]
        self.store.update_run(run_id, status="running", started=time.time(), message="starting")
        self.hub.publish({"type": "state", "run": self.get(run_id)})
        result: dict[str, Any] = {}
        try:
            result = EXECUTORS[run["kind"]](activity)
            status, reason = "succeeded", None
        except RunAborted as error:
            status, reason, result = "aborted", str(error), error.result
        except RunEnded as error:
            status, reason, result = "failed", str(error), error.result
        except ApiError as error:
            status, reason = "failed", error.message
        except RemoteError as error:
            log.warning("run %s failed: %s: %s", run_id, error.code, error.reply.message)
            status, reason = "failed", person_reason(error.reply.message)
        except Exception as error:
            log.exception("run %s failed", run_id)
            # A sentence for the person; the exception's type stays in the server log above.
            status, reason = "failed", person_reason(str(error)) or "the run stopped on an internal error"
        if status == "failed" and activity.abort_requested.is_set():
            status, reason = "aborted", f"aborted by request ({reason})"
        if status != "succeeded" and self._stopping:
            status, reason = "interrupted", INTERRUPTED_REASON
        try:
            activity.close_log(status, reason)  # the log is whole before anyone hears the run ended
        except Exception as error:
            log.exception("run %s: closing its log failed", run_id)
            if status == "succeeded":
                status, reason = "failed", f"closing the log failed: {error}"
        samples = activity.log.samples_written if activity.log is not None else 0
        if status == "interrupted" and activity.interrupting:
            # Left `running` in the store, as after a crash: the next start marks it interrupted
            # and completes its log from the stored record (recovery.py), which this stop skipped.
            self.store.update_run(run_id, samples=samples, message="the backend is stopping")
            return
        self.store.update_run(run_id, status=status, reason=reason, result=result, finished=time.time(),
                              samples=samples, progress=1.0 if status == "succeeded" else self.store.run(run_id)["progress"],
                              message=status if reason is None else reason)
        self.hub.publish({"type": "state", "run": self.get(run_id)})


_TYPE_PREFIX = re.compile(r"(?:(?<=^)|(?<=: )|(?<=; ))(?:[A-Za-z_][A-Za-z0-9_.]*(?:Error|Exception|Warning): )+")


def person_reason(message: str) -> str:
    """A failure's message without the Python exception types that layers below prefixed it with
    ("RuntimeError: StageError: the stage faulted" -> "the stage faulted"); the types are in the log."""
    return _TYPE_PREFIX.sub("", message.strip())


def public_run(run: dict[str, Any]) -> dict[str, Any]:
    result = run.get("result") or {}
    public = RunPublic(
        id=run["id"], kind=run["kind"], stage=run["stage"], name=run["name"], status=run["status"],
        progress=run["progress"], message=run["message"], reason=run["reason"], metrics=result.get("metrics"),
        models=result.get("models"), datasets=result.get("datasets"), spec=run["spec"], batch=run["batch"],
        ref=run["ref"], created=run["created"], started=run["started"], finished=run["finished"],
        samples=run["samples"], log=f"/api/runs/{run['id']}/log" if run.get("log") else None,
        summary=result.get("summary"), records=result.get("records"))
    return public.model_dump(mode="json")
