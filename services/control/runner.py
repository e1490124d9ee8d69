"""One tracking run: resolve the request, run it on the stage in its placement, score it."""

from __future__ import annotations

from typing import Any, Callable

import numpy as np
import zenoh

from piezolab.control import controller_from_json
from piezolab.control.tuning import ziegler_nichols
from piezolab.models import model_from_json
from piezolab.metrics import tracking_metrics
from piezolab.signals import design
from services.control.messages import TrackingRequest
from services.ident.client import IdentClient
from services.stage.client import ChunkSink, Recording, StageClient, run_remote_loop


def references(request: TrackingRequest, info) -> dict[str, np.ndarray]:
    """Design each axis' reference against the stage's rated stroke (raises naming the field)."""
    axis_names = [axis.name for axis in info.axes]
    out = {}
    for axis, spec in request.axes.items():
        if axis not in axis_names:
            raise ValueError(f"axes.{axis}: stage {info.id!r} has axes {axis_names}")
        output_range = next(a.output_range for a in info.axes if a.name == axis)
        out[axis] = design(spec.reference.type, spec.reference.params, info.sample_rate,
                           value_range=tuple(output_range), max_samples=info.max_samples).samples
    return out


TUNINGS = ("ziegler_nichols",)


def _model_json(ident: IdentClient | None, field: str, value: Any) -> Any:
    if not isinstance(value, str):
        return value
    if ident is None:
        raise ValueError(f"controller.{field}: a model id needs the identification service")
    return ident.model_of(value)["model"]


def apply_tuning(spec: dict[str, Any], tuning_model: Any) -> dict[str, Any]:
    """``"tuning": "ziegler_nichols"`` → the gains kp, ki, kd from ``tuning_model`` (the classic
    rule on its linearisation, piezolab.control.tuning; ``rule`` and ``trim`` optional)."""
    spec = dict(spec)
    tuning = spec.pop("tuning")
    if tuning not in TUNINGS:
        raise ValueError(f"controller.tuning: {tuning!r} is not one of {list(TUNINGS)}")
    if tuning_model is None:
        raise ValueError("controller.tuning: Ziegler–Nichols needs a model (pid: 'model'; ff_pid: 'tuning_model')")
    zn = ziegler_nichols(model_from_json(tuning_model), rule=spec.pop("rule", "classic"), trim=spec.pop("trim", 1.0))
    spec.update(kp=zn.kp, ki=zn.ki, kd=zn.kd)
    return spec


def resolve_controller(spec: dict[str, Any], reference: np.ndarray, ident: IdentClient | None) -> dict[str, Any]:
    """Replace model ids by the models' JSON, a tuning by its gains, ``"reference": "auto"`` by the samples."""
    spec = dict(spec)
    if "model" in spec:
        spec["model"] = _model_json(ident, "model", spec["model"])
    if "tuning" in spec:
        # pid: tuned from its own model (which a PID does not keep); ff_pid: from tuning_model,
        # since its model is the feedforward's (XT 5.2 tunes on the sandwich, feeds forward the Hammerstein).
        source = spec.pop("model", None) if spec.get("type") == "pid" else _model_json(
            ident, "tuning_model", spec.pop("tuning_model", None))
        spec = apply_tuning(spec, source)
    if spec.get("reference") == "auto":
        spec["reference"] = [float(value) for value in reference]
    controller_from_json(spec)  # fail here, with the field, rather than on the stage
    return spec


def run_tracking(session: zenoh.Session, request: TrackingRequest, progress: Callable[[float, str], None],
                 owner: str, default_ident: str = "ident1",
                 on_chunk: ChunkSink | None = None) -> tuple[Recording, dict[str, Any]]:
    """Run ``request`` on its stage; ``on_chunk`` sees the recorded columns as they arrive.

    In the co-located placement the chunks are the stage's reply frames (every column); in
    the remote placement the record is whole only when the loop closes, so ``on_chunk`` is
    called once at the end with it.
    """
    stage = StageClient(session, request.stage)
    info = stage.info()
    refs = references(request, info)
    ident = IdentClient(session, request.ident or default_ident) if any(
        isinstance(a.controller.get(key), str) for a in request.axes.values() for key in ("model", "tuning_model")) else None
    specs = {axis: resolve_controller(a.controller, refs[axis], ident) for axis, a in request.axes.items()}
    preposition = {axis: float(refs[axis][0]) - a.initial_offset_um
                   for axis, a in request.axes.items()} if any(a.initial_offset_um for a in request.axes.values()) else None
    progress(0.1, f"running on {request.stage} ({request.placement})")
    lease = stage.acquire(owner).lease
    try:
        if request.placement == "colocated":
            recording = stage.run_colocated(specs, refs, lease=lease, reset=info.simulated, preposition=preposition,
                                            chunk_samples=request.chunk_samples, on_chunk=on_chunk)
        else:
            recording = run_remote_loop(stage, specs, refs, lease=lease, reset=info.simulated,
                                        preposition=preposition, watchdog_ms=request.watchdog_ms)
            if on_chunk is not None:
                on_chunk(recording.columns, 0)
    finally:
        stage.release(lease)
    start = recording.summary.preposition_samples
    metrics = {axis: tracking_metrics(recording.columns[f"{axis}.reference"][start:],
                                      recording.columns[f"{axis}.measured"][start:], info.sample_rate)
               for axis in request.axes}
    return recording, {"metrics": metrics, "summary": recording.summary.model_dump(), "fs": info.sample_rate,
                       "preview": {axis: specs[axis].get("preview_samples", 0) for axis in specs}}
