"""``piezolab control``: tracking runs as queued jobs on the bus.

Keys (``piezolab/control/<id>/…``): ``runs/submit`` (:class:`TrackingRequest`),
``runs/status``, ``runs/list``, ``runs/cancel`` (``{"job"}``), ``runs/record``
(:class:`RecordRequest`, ``{"job", "start", "rows"}`` → those rows of the stored record as
one frame, read from the file without the rest); ``runs/events`` is published on every
change, and ``runs/<job>/record`` carries the recorded chunks of a running job as frames
(docs/stage-protocol.md's layout; header ``{"job", "final": false}``, then one frame with
no samples and ``"final": true``) so that a run log can be written while the run goes.
Liveliness ``alive``. Each finished run is stored under
``<data_dir>/control/<id>/runs/<job>.npz`` (every recorded column) and ``.json``.
"""

from __future__ import annotations

import io
import json
import struct
import zipfile
from pathlib import Path
from typing import Any, Callable

import numpy as np
import zenoh

from piezolab.control.compiled import warm_up_client, warm_up_steps
from services.bus import frames, rpc
from services.bus.rpc import RemoteError
from services.control.checks import SpecProblem, check_controllers
from services.control.messages import RecordRequest, TrackingRequest
from services.control.runner import reference_passes, run_tracking
from services.files import atomic_write
from services.job_service import JobService
from services.jobs import Job, JobFailed
from services.stage.client import StageClient

ROLE = "control"


def compile_remote_stepper() -> None:
    """Compile (or load from numba's cache) the kernels the remote placement steps controllers
    with, before the service says it is ready (its liveliness token and ready line come after):
    on a cold cache they take ~30 s (``python -m piezolab.control.warm``, which ``make setup``
    runs, fills the cache: then ~0.5 s), which inside an open lockstep loop would trip the
    stage's watchdog, and before a queued run would hold ``runs/submit``'s first job."""
    warm_up_client()  # all axes' controllers compiled
    warm_up_steps()  # a mix of compiled and Python controllers (each kind's own kernel)


class ControlService(JobService):
    role = ROLE
    jobs_topic = "runs"

    def __init__(self, session: zenoh.Session, service_id: str, data_dir: Path, *, ident_id: str = "ident1") -> None:
        compile_remote_stepper()
        self.ident_id = ident_id
        self.runs_dir = Path(data_dir) / "control" / service_id / "runs"
        self.runs_dir.mkdir(parents=True, exist_ok=True)
        super().__init__(session, service_id)
        self.serve({"runs/submit": self._on_submit, "runs/record": self._on_record})

    def lane(self, spec: dict[str, Any]) -> str:
        return spec["stage"]  # a stage is exclusive; runs on two stages go in parallel

    def _on_submit(self, query: zenoh.Query) -> dict:
        request = rpc.parse(query, TrackingRequest)
        self._check(request)
        return self.queue.submit(request.model_dump()).public()

    def _check(self, request: TrackingRequest) -> None:
        """Refuse, naming the field, what the backend refuses at submission (services/control/checks.py):
        a job may come straight from the bus. The models it names are not fetched here (the
        run does that when it starts), so a controller that names one gets the checks that
        need no model."""
        try:
            info = StageClient(self.session, request.stage, timeout_s=3.0).info()
        except RemoteError as error:
            raise rpc.RequestError("invalid" if error.code == "not_found" else error.code,
                                   f"stage: no stage {request.stage!r} answered on the bus ({error})",
                                   field="stage") from None
        try:
            passes = reference_passes(request, info)
            references = {axis: np.tile(values, request.axes[axis].repeat) for axis, values in passes.items()}
            check_controllers(request, info, references, lambda model, field: None)
        except SpecProblem as problem:
            raise rpc.RequestError("invalid", str(problem), field=problem.field) from None
        except ValueError as error:  # reference_passes: "axes.<axis>…: …"
            field = str(error).split(":", 1)[0]
            raise rpc.RequestError("invalid", str(error), field=field if field.startswith("axes.") else None) from None

    def _on_record(self, query: zenoh.Query) -> bytes:
        request = rpc.parse(query, RecordRequest)
        job = self.find(request.job)
        path = self.runs_dir / f"{job.id}.npz"
        if not path.exists():
            raise rpc.RequestError("not_found", f"job {job.id!r} has no stored record (status {job.status})", field="job")
        columns, n_samples = stored_rows(path, request.start, request.rows)
        return frames.encode(columns, start_index=request.start, header={"job": job.id, "n_samples": n_samples})

    def run_job(self, job: Job, progress: Callable[[float, str], None]) -> dict[str, Any]:
        spec, job_id = job.spec, job.id
        request = TrackingRequest.model_validate(spec)
        # Reliable and blocking: a slow log writer slows the relay rather than losing samples.
        relay = self.session.declare_publisher(self.key(f"runs/{job_id}/record"),
                                               congestion_control=zenoh.CongestionControl.BLOCK)

        def on_chunk(columns: dict[str, np.ndarray], start: int) -> None:
            relay.put(frames.encode(columns, start_index=start, header={"job": job_id, "final": False}))

        try:
            recording, result = run_tracking(self.session, request, progress, owner=f"control:{self.service_id}:{job_id}",
                                             default_ident=self.ident_id, on_chunk=on_chunk,
                                             owner_alive=self.key("alive"))
        finally:
            relay.put(frames.encode({}, header={"job": job_id, "final": True}))
            relay.undeclare()
        # Stored whatever the run's end: an aborted or faulted run keeps what it recorded.
        buffer = io.BytesIO()
        np.savez(buffer, **{name.replace(".", "__"): values for name, values in recording.columns.items()})
        atomic_write(self.runs_dir / f"{job_id}.npz", buffer.getvalue())
        atomic_write(self.runs_dir / f"{job_id}.json", json.dumps({"request": spec, **result}).encode())
        result = {**result, "record": str(self.runs_dir / f"{job_id}.npz")}
        if result["ended"] == "fault":
            raise JobFailed(f"the stage faulted: {result['summary']['fault']}", result)
        return result


def stored_rows(path: Path, start: int = 0, rows: int | None = None) -> tuple[dict[str, np.ndarray], int]:
    """Rows ``start`` … ``start + rows - 1`` of every column of a stored record (``np.savez``'s
    ``.npz``, whose members are stored uncompressed: each is read from its offset in the file,
    not whole), and the record's length."""
    columns: dict[str, np.ndarray] = {}
    n_samples = 0
    with zipfile.ZipFile(path) as archive, open(path, "rb") as file:
        for info in archive.infolist():
            name = info.filename.removesuffix(".npy").replace("__", ".")
            if info.compress_type != zipfile.ZIP_STORED:  # not written by this service: read it whole
                with archive.open(info) as member:
                    values = np.lib.format.read_array(member)
                n_samples = len(values)
                columns[name] = values[start:None if rows is None else start + rows].copy()
                continue
            file.seek(info.header_offset)
            local = file.read(30)  # a zip local file header: name and extra field lengths at 26
            name_length, extra_length = struct.unpack("<HH", local[26:30])
            file.seek(info.header_offset + 30 + name_length + extra_length)
            version = np.lib.format.read_magic(file)
            shape, _, dtype = (np.lib.format.read_array_header_1_0(file) if version == (1, 0)
                                     else np.lib.format.read_array_header_2_0(file))
            if len(shape) != 1 or dtype.hasobject:
                raise ValueError(f"{path}: {info.filename} is not one column (shape {shape}, dtype {dtype})")
            n_samples = shape[0]
            first = min(start, n_samples)
            count = n_samples - first if rows is None else min(rows, n_samples - first)
            file.seek(file.tell() + first * dtype.itemsize)
            columns[name] = np.frombuffer(file.read(count * dtype.itemsize), dtype=dtype, count=count)
    return columns, n_samples
