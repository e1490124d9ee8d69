"""A tracking run: the control service runs it on the stage; the backend logs it as it goes.

The control service publishes the recorded chunks of its job on ``runs/<job>/record``
(services/control/service.py); this executor subscribes before submitting, writes each
chunk to the run's log and to the live watchers, and once the job has ended checks the log
against the record the control service stored, filling in whatever did not arrive (a
relay is reliable on one link, but a log must be complete whatever the path was).
"""

from __future__ import annotations

import queue
import threading
import time
from typing import Any

import numpy as np
import zenoh

from backend.runs.activity import RunAborted, RunActivity, RunEnded
from backend.runs.plan import invalid, tracking_references
from backend.runs.provenance import ALLOW_FOREIGN, foreign_reason, log_attachment
from backend.runs.schemas import TrackingRunCreate
from backend.runs.presence import Presence, wait_for_token
from services.bus import frames, keys
from services.bus.rpc import RemoteError
from services.control.client import ControlClient
from services.control.messages import TrackingRequest
from services.ident.client import IdentClient
from services.jobs import TERMINAL
from services.stage.client import StageClient

RUN_REF = "run:"
MODEL_KEYS = ("model", "tuning_model")  # controller fields that name a model (ff_pid tunes on a second one)  # "run:<ref>/<axis>/<method>": a model produced by an earlier run of the same batch
FINAL_FRAME_WAIT_S = 5.0
RELAY_QUIET_S = 0.25  # a run that ends without the relay's final frame: this long without one and it is over
RELAY_MAX_FRAMES = 64  # recorded chunks waiting for the log: 64 x 3000 samples x 5 columns ~ 8 MB
CONTROL_WAIT_S = 60.0  # a control service restarted by `piezolab up` is back within this (numba's cache loaded)
STATUS_TIMEOUT_S = 5.0
SALVAGE_WAIT_S = 2.0  # a job's status is a quick answer; a service that is gone is seen by its token first
SIMULATED_REMOTE_WATCHDOG_MS = 2000.0
# After the stage's token went: how long the control service may take to relay the stage's last
# rows and end its job (the stage sends them within its close, services/stage/service.py CLOSE_WAIT_S).
STAGE_GONE_WAIT_S = 6.0


def resolve_model_refs(activity: RunActivity, spec: dict[str, Any]) -> dict[str, Any]:
    """Replace ``"run:<ref>/<axis>/<method>"`` model references by model ids (that run must have succeeded)."""
    spec = {**spec, "axes": {axis: dict(a) for axis, a in spec["axes"].items()}}
    for axis, axis_spec in spec["axes"].items():
        controller = dict(axis_spec["controller"])
        for key in MODEL_KEYS:
            model = controller.get(key)
            if isinstance(model, str) and model.startswith(RUN_REF):
                controller[key] = _run_model(activity, model, f"axes.{axis}.controller.{key}")
        axis_spec["controller"] = controller
    return spec


def _run_model(activity: RunActivity, model: str, field: str) -> str:
    """The model id that ``run:<ref>/<axis>/<method>`` names (an earlier run of this batch)."""
    try:
        ref, ref_axis, method = model[len(RUN_REF):].split("/")
    except ValueError:
        raise invalid(field, f"{model!r}: expected run:<ref>/<axis>/<method>") from None
    source = activity.store.batch_run_by_ref(activity.batch, ref) if activity.batch else None
    if source is None:
        raise invalid(field, f"{model!r}: no run named {ref!r} in this batch")
    if source["status"] != "succeeded":
        raise invalid(field, f"{model!r}: run {source['id']} ({ref}) is {source['status']}, not succeeded")
    try:
        model_id = source["result"]["models"][ref_axis][method]
    except KeyError:
        raise invalid(field, f"{model!r}: run {source['id']} produced no {method} model for axis {ref_axis}") from None
    why = None if activity.spec.get(ALLOW_FOREIGN) else foreign_reason(
        {"stage": source["stage"], "axis": ref_axis}, activity.spec["stage"], field.split(".")[1])
    if why:
        raise invalid(field, f"{model!r}: the model {why}")
    return model_id


def stored_model_ids(activity: RunActivity, spec: dict[str, Any]) -> dict[str, Any]:
    """REST model ids (ident job ids) -> the ident service's stored model ids, which outlive its restarts."""
    spec = {**spec, "axes": {axis: dict(a) for axis, a in spec["axes"].items()}}
    for axis_spec in spec["axes"].values():
        controller = dict(axis_spec["controller"])
        for key in MODEL_KEYS:
            known = activity.store.model(controller[key]) if isinstance(controller.get(key), str) else None
            if known and known["model_ref"]:
                controller[key] = known["model_ref"]
        axis_spec["controller"] = controller
    return spec


class _Relay:
    """Frames of the control service's jobs, kept in order until this run's job id is known."""

    def __init__(self, activity: RunActivity, key: str, max_frames: int = RELAY_MAX_FRAMES) -> None:
        self.activity = activity
        self.job: str | None = None
        self.final = threading.Event()
        # Bounded: a stage can record faster than the log is written (a co-located run sends
        # its chunks as fast as it simulates), and an unbounded queue held whole runs in memory.
        self._frames: queue.Queue = queue.Queue(maxsize=max_frames)
        self.overflowed = False
        self.last_frame_at = time.monotonic()
        self._discarding = False
        # Called on Zenoh's own thread (indirect=False): zenoh-python's default hands a Python
        # callback its samples through an unbounded channel, which held a whole fast run's
        # frames when this relay could not keep up. _on_sample only decodes and queues (or drops).
        self._subscriber = activity.session.declare_subscriber(
            key, zenoh.handlers.Callback(self._on_sample, indirect=False))
        self._worker = threading.Thread(target=self._write, name=f"relay-{activity.run_id}", daemon=True)
        self.error: Exception | None = None

    def start(self, job: str) -> None:
        self.job = job
        self._worker.start()

    def _on_sample(self, sample) -> None:
        # Zenoh's callback thread: decode and hand over; the log is written on our own thread.
        # Once the queue is full, every later frame is dropped (not just some): the log stays
        # a contiguous prefix of the record, and _complete_log fills in the rest from the
        # control service's stored record when the job has ended. Live watchers miss those samples.
        self.last_frame_at = time.monotonic()
        if self.overflowed:
            return
        try:
            self._frames.put_nowait(frames.decode(sample.payload.to_bytes()))
        except queue.Full:
            self.overflowed = True

    def discard(self) -> None:
        """Drop the frames not written yet (and any to come)."""
        self._discarding = True

    def _write(self) -> None:
        while True:
            frame = self._frames.get()
            if frame is None:
                return
            if frame.header.get("job") != self.job or self._discarding:
                continue
            if frame.header.get("final"):
                self.final.set()
                continue
            try:
                self.activity.record(frame.columns, frame.start_index)
            except Exception as error:  # keep draining; the fill-in from the stored record repairs the log
                self.error = error

    def wait_quiet(self, quiet_s: float, max_s: float) -> None:
        """Until no frame has come for ``quiet_s`` (at most ``max_s``): the end of a relay that has no final frame."""
        deadline = time.monotonic() + max_s
        while time.monotonic() < deadline and time.monotonic() - self.last_frame_at < quiet_s:
            time.sleep(0.02)

    def close(self) -> None:
        self._subscriber.undeclare()
        self._frames.put(None)  # blocks until the writer has room: it is draining, the subscriber is gone
        if self._worker.is_alive():
            self._worker.join(timeout=30)


def execute(activity: RunActivity) -> dict[str, Any]:
    spec_dict = resolve_model_refs(activity, activity.spec)
    spec = TrackingRunCreate.model_validate(stored_model_ids(activity, spec_dict))
    settings = activity.settings
    stage = StageClient(activity.session, spec.stage)
    info = stage.info()
    refs = tracking_references(spec, info, settings.max_samples)
    activity.open_log(info.sample_rate, len(next(iter(refs.values()))))
    control = ControlClient(activity.session, settings.control_id, timeout_s=STATUS_TIMEOUT_S)
    request = TrackingRequest(stage=spec.stage, placement=spec.placement, axes=spec.axes, ident=settings.ident_id,
                              name=activity.run_id, watchdog_ms=spec.watchdog_ms or _default_watchdog_ms(spec, info))

    control_key = keys.service("control", settings.control_id, "alive")
    if not wait_for_token(activity.session, control_key, CONTROL_WAIT_S,
                          lambda: activity.waiting(f"waiting for the control service {settings.control_id!r}")):
        raise RunEnded(f"the control service {settings.control_id!r} is not on the bus (no liveliness token "
                       f"{control_key} within {CONTROL_WAIT_S:.0f} s)")
    relay = _Relay(activity, control.record_key("*"))
    presence = Presence(activity.session, {
        f"the control service {settings.control_id!r}": control_key,
        _stage_presence(spec.stage): keys.stage(spec.stage, keys.STAGE_ALIVE)})
    try:
        job = control.submit(request)["job"]
        activity.store.update_run(activity.run_id, result={"control_job": job})  # for a restarted backend's recovery
        relay.start(job)
        # Cancel first, then the stage's abort: the stage marks the job's lease aborted, so a
        # loop that has not begun yet begins aborted (services/stage/leases.py).
        activity.on_abort(lambda: (control.cancel(job), stage.abort()))
        try:
            status = _wait(activity, control, job, presence, len(next(iter(refs.values()))), _stage_presence(spec.stage))
        except RunEnded as ended:
            kept = _kept_record(stage, f"control:{settings.control_id}:{job}")
            if kept is None or not kept.header.get("running"):
                # What is left is writing rows held here: the stage's next run may start, and
                # the run's message says why it ends while its log is completed.
                activity.release_stage(str(ended))
            if kept is not None:
                _log_missing_rows(activity, kept)
            relay.wait_quiet(RELAY_QUIET_S, FINAL_FRAME_WAIT_S)  # frames relayed just before the job's end
            raise
        if activity.interrupting:
            relay.discard()  # the next start writes the log anew from the control service's record
        else:
            relay.final.wait(0.0 if relay.overflowed else FINAL_FRAME_WAIT_S)  # an overflowed relay drops the final frame
        # The stage left after its last rows (the job still ended with them): that is the run's reason.
        stage_gone = presence.reason() if presence.only_gone(_stage_presence(spec.stage)) else None
    finally:
        relay.close()
        presence.close()
    result = status.get("result")
    if result and result.get("summary") and not activity.interrupting:
        # Whatever the end: the log gets every sample the stage recorded.
        _complete_log(activity, control, job, result)
    ended = {"metrics": (result or {}).get("metrics"), "summary": (result or {}).get("summary"),
             "preview": (result or {}).get("preview"), "control_job": job} if result else {}
    if stage_gone is not None and not activity.abort_requested.is_set():
        raise RunEnded(stage_gone, result=ended)  # the true reason (the job says only how its loop ended)
    if activity.abort_requested.is_set():
        raise RunAborted(activity.abort_reason, result=ended)
    if result and result.get("ended") == "aborted":
        raise RunAborted("the stage aborted the loop (an abort sent to the stage by another client)", result=ended)
    if status["status"] != "succeeded":
        raise RunEnded(status.get("error") or f"the control service's job ended {status['status']}", result=ended)
    models = _models_used(activity, spec_dict)
    return {**ended, "models": models}


def _default_watchdog_ms(spec: TrackingRunCreate, info) -> float | None:
    """A simulated stage waits for each remote command (lockstep): a generous watchdog there
    only catches a controller that died, not one that is slower than real time. A real
    stage keeps its own setting."""
    return SIMULATED_REMOTE_WATCHDOG_MS if spec.placement == "remote" and info.simulated else None


def _stage_presence(stage: str) -> str:
    return f"the stage {stage!r}"


def _wait(activity: RunActivity, control: ControlClient, job: str, presence: Presence, total: int,
          stage_name: str) -> dict[str, Any]:
    """Poll the job until it ends (an aborted job ends too, within the stage's stop: it keeps its record).

    A service of the run that leaves the bus ends the run at once with that reason (the
    stage, seeing its controller go, has stopped and gone safe by itself)."""
    progress = SamplesProgress(total)
    stage_gone_at: float | None = None
    while True:
        gone = presence.reason()
        if gone is not None and not presence.only_gone(stage_name):
            raise RunEnded(gone)  # the control service went: nobody will relay more
        if gone is not None:
            # The stage went, its controller is here: a stage that stops sends its last rows
            # before its token goes, and they reach the log through the control service, which
            # ends the job once they stop coming. Wait for that end (bounded), not less.
            if stage_gone_at is None:
                stage_gone_at = time.monotonic()
                activity.say(f"{gone}; waiting for the rows it sent")  # the true reason, at once
            if time.monotonic() - stage_gone_at > STAGE_GONE_WAIT_S:
                raise RunEnded(gone)
        try:
            status = control.status(job)
        except RemoteError as error:
            gone = presence.check()
            if gone is not None and not presence.only_gone(stage_name):
                raise RunEnded(gone) from None
            if error.field == "job":  # the service is there but does not know the job
                raise
            if gone is not None:
                time.sleep(0.05)  # the stage went; its controller is still relaying (bounded above)
            continue  # no answer in time (a busy service, e.g. preparing a long reference): it is there, ask again
        if status["status"] in TERMINAL:
            return status
        activity.progress(*progress(activity.log.samples_written, status.get("message") or ""))
        if activity.abort_requested.is_set():
            control.cancel(job)
        time.sleep(0.05)


def _kept_record(stage: StageClient, owner: str) -> frames.Frame | None:
    """The control service died mid-run: the loop's record as the stage kept it (None: not this job's, or the stage is gone).

    The stage stops within 1 ms of stage time once it sees the holder's token go, then
    ramps to safe ("aborting"): its record is final only when its header says the loop is
    no longer running (a record taken while "aborting" can miss the loop's last block).
    Read before the stage's lane is released: the stage's next loop replaces it.
    """
    deadline = time.monotonic() + SALVAGE_WAIT_S
    try:
        kept = stage.last_record()
        while kept.header.get("running") and time.monotonic() < deadline:
            time.sleep(0.02)
            kept = stage.last_record()
    except RemoteError:
        return None  # the stage is gone too: what was relayed is all there is
    if kept.header.get("owner") != owner or not kept.n_samples:
        return None
    return kept


def _log_missing_rows(activity: RunActivity, kept: frames.Frame) -> None:
    """Log the rows of the stage's kept record that the relay had not brought."""
    missing = activity.missing_rows({name: len(values) for name, values in kept.columns.items()})
    for start, names in missing.items():
        activity.event("log_filled", f"samples {start}..{kept.n_samples} of {sorted(names)} from the stage's record "
                                     "(its controller went away)")
        activity.record({name: kept.columns[name][start:] for name in names}, start)


class SamplesProgress:
    """A run's progress as the samples logged of the samples its reference has, with an ETA from the rate so far."""

    def __init__(self, total: int) -> None:
        self.total = max(1, total)
        self._first: tuple[float, int] | None = None  # (time, samples) when samples first came

    def __call__(self, done: int, message: str) -> tuple[float, str]:
        done = min(done, self.total)
        if done == 0:
            return 0.0, message or "starting"
        now = time.monotonic()
        if self._first is None:
            self._first = (now, done)
        elapsed, since = now - self._first[0], done - self._first[1]
        eta = f", about {(self.total - done) * elapsed / since:.0f} s to go" if since > 0 and elapsed > 0 else ""
        return done / self.total, f"{done} of {self.total} samples{eta}"


def _complete_log(activity: RunActivity, control: ControlClient, job: str, result: dict[str, Any]) -> None:
    """Fill in, column by column, whatever of the stored record the log has not had (the relay is
    live and best effort; a remote run's stage-side columns come after its loop)."""
    n_samples = int(result["summary"]["n_samples"])  # pre-positioning included: the record starts with it
    if n_samples == 0:
        return
    expected = {f"{axis}.{signal}" for axis in activity.spec["axes"] for signal in ("command", "applied", "measured")}
    if not activity.missing_rows({name: n_samples for name in expected}) and activity.log.samples_written >= n_samples:
        return  # every row of the stage's columns came live: no need to fetch the stored record
    stored = ControlClient(control.session, control.service_id).record(job)  # in pieces, each with the default timeout
    missing = activity.missing_rows({name: len(values) for name, values in stored.columns.items()})
    for start, names in missing.items():
        columns = {name: np.asarray(stored.columns[name])[start:] for name in names}
        activity.event("log_filled", f"samples {start}..{stored.n_samples} of {sorted(names)} from the control "
                                     "service's record")
        activity.record(columns, start)


def _models_used(activity: RunActivity, spec: dict[str, Any]) -> dict[str, dict[str, str]]:
    """Per axis, method -> model id of the models the controllers were built from; attached to the log."""
    used: dict[str, dict[str, str]] = {}
    ident = None
    for axis, axis_spec in spec["axes"].items():
        for key in MODEL_KEYS:
            model_id = axis_spec["controller"].get(key)
            if not isinstance(model_id, str):
                continue
            ident = ident or IdentClient(activity.session, activity.settings.ident_id)
            known = activity.store.model(model_id)
            record = ident.model(known["model_ref"]) if known and known["model_ref"] else ident.model_of(model_id)
            used.setdefault(axis, {})[record.get("method", "model")] = model_id
            activity.log.attach_model(f"{axis}.{record.get('method', 'model')}", log_attachment(model_id, known, record))
    return used
