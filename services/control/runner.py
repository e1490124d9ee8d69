"""One tracking run: resolve the request, run it on the stage in its placement, score it.

A reference may be played ``repeat`` times in a row (the metrics are then the last pass's,
with every pass's max error beside them); a compound controller's metrics carry Theorem 1's
certificate computed from the record (:func:`piezolab.control.certificate.record_certificate`).
"""

from __future__ import annotations

from typing import Any, Callable

import numpy as np
import zenoh

from piezolab.control import controller_from_json
from piezolab.control.certificate import record_certificate
from piezolab.control.tuning import ziegler_nichols
from piezolab.models import SecondOrderModel, model_from_json
from piezolab.metrics import per_pass_metrics, tracking_metrics
from piezolab.signals import SignalValidationError, design
from services.bus.messages import LoopSummary
from services.control.messages import TrackingRequest
from services.ident.client import IdentClient
from services.stage.client import ChunkSink, Recording, StageClient, StageError, run_remote_loop


def reference_passes(request: TrackingRequest, info) -> dict[str, np.ndarray]:
    """One pass of each axis' reference, designed against the stage's rated stroke (raises naming the field).

    The stage plays ``repeat`` passes of it; ``max_samples`` applies to all of them together.
    """
    axis_names = [axis.name for axis in info.axes]
    out = {}
    for axis, spec in request.axes.items():
        if axis not in axis_names:
            raise ValueError(f"axes.{axis}: stage {info.id!r} has axes {axis_names}")
        output_range = next(a.output_range for a in info.axes if a.name == axis)
        try:
            out[axis] = design(spec.reference.type, spec.reference.params, info.sample_rate,
                               value_range=tuple(output_range), max_samples=info.max_samples).samples
        except SignalValidationError as error:
            first = error.errors[0] if error.errors else None
            where = f"axes.{axis}.reference" + (f".{first.field}" if first and first.field else "")
            raise ValueError(f"{where}: {first.message if first else error}") from None
        played = len(out[axis]) * spec.repeat
        if played > info.max_samples:
            raise ValueError(f"axes.{axis}.repeat: {spec.repeat} passes of {len(out[axis])} samples are {played} "
                             f"samples; the stage's limit is {info.max_samples}")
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


TUNED = "tuned"
TUNE_SAMPLES = 30_000  # the filter is chosen on the reference's first second at 30 kHz (its cost grows with it)


def apply_filter_tuning(spec: dict[str, Any], reference: np.ndarray, tune: bool = True) -> tuple[dict[str, Any], Any]:
    """An IMC's ``"a_f": "tuned"`` → the (a_F, n) :func:`~piezolab.control.imc_tuning.tune_imc_filter`
    chooses on its model for ``reference``, with the noise and held-out error the model's
    identification run recorded (``fitted_on.uncertainty``, :mod:`piezolab.identify.uncertainty`).

    Returns the spec and the :class:`~piezolab.control.imc_tuning.FilterChoice` (None when
    ``tune`` is False: the checks at submission only see that it can be done, with XT's filter
    standing in, since the choice simulates the loop 21 times).
    """
    from piezolab.control.imc_tuning import GAIN_MARGIN, GRID, SKIP_SAMPLES, tune_imc_filter

    spec = dict(spec)
    if spec.get("type") != "imc":
        raise ValueError(f"controller.a_f: {TUNED!r} is an IMC's filter; a {spec.get('type')} controller has none")
    if "n" in spec:
        raise ValueError(f"imc.n: the tuned filter chooses n too; leave n out with a_f {TUNED!r}")
    model = model_from_json(spec["model"])
    figures = (getattr(model, "fitted_on", None) or {}).get("uncertainty")
    if not figures or figures.get("noise_um") is None:
        raise ValueError(f"imc.a_f: {TUNED!r} needs the noise of the model's identification records, which this "
                         "model does not carry (it was fitted before they were recorded, or outside an "
                         "identification run): identify it again, or give a_f a number")
    samples = np.asarray(reference, dtype=np.float64)[:TUNE_SAMPLES]
    if len(samples) <= SKIP_SAMPLES:
        raise ValueError(f"imc.a_f: {TUNED!r} scores the filter after {SKIP_SAMPLES} samples; the reference has "
                         f"{len(samples)}")
    settings = {key: spec[key] for key in ("form", "preview", "filter_start", "dropped_zeros", "h_inverse", "u_min",
                                           "u_max") if key in spec}
    margin = figures.get("heldout_relative_error")
    spec["a_f"], spec["n"] = GRID[0]
    if not tune:
        return spec, None
    choice = tune_imc_filter(model, samples, float(figures["noise_um"]),
                             gain_margin=GAIN_MARGIN if margin is None else float(margin), **settings)
    spec["a_f"], spec["n"] = choice.a_f, choice.n
    return spec, choice


def compound_linear_part(spec: dict[str, Any]) -> dict[str, Any]:
    """A compound controller's ``model`` (a second_order model's JSON) → its k_over_T, c_over_T, m_over_T."""
    spec = dict(spec)
    model = model_from_json(spec.pop("model"))
    if not isinstance(model, SecondOrderModel):
        raise ValueError(f"controller.model: a compound controller needs a second_order model (CC eq. 3's m/T, c/T, "
                         f"k/T), got a {getattr(model, 'model_type', type(model).__name__)} model")
    given = sorted(set(spec) & {"k_over_T", "c_over_T", "m_over_T"})
    if given:
        raise ValueError(f"controller.model: give either a model or {', '.join(given)}, not both")
    spec.update(model.controller_settings())
    if spec.get("inputs") == "dahl" and spec.get("dahl_length_um") is None:
        if model.friction_length_um is None:
            raise ValueError("compound.dahl_length_um: the 'dahl' input needs the stage's Dahl length and the model's "
                             "identification found none (its records lacked slow travel with reversals; see "
                             "piezolab.identify.friction): give dahl_length_um, or use inputs 'paper'")
        spec["dahl_length_um"] = float(model.friction_length_um)
    return spec


def resolve_controller(spec: dict[str, Any], reference: np.ndarray, ident: IdentClient | None,
                       reference_pass: np.ndarray | None = None, *, tune: bool = True,
                       notes: dict[str, Any] | None = None) -> dict[str, Any]:
    """Replace model ids by the models' JSON, a tuning by its gains, ``"reference": "auto"`` by the
    samples, an IMC's ``"a_f": "tuned"`` by the filter chosen on its model (:func:`apply_filter_tuning`;
    with ``tune`` False only checked; the choice goes to ``notes["imc_filter"]``).

    ``reference`` is what the stage plays (every pass); a compound controller gets
    ``reference_pass`` instead (one pass, default the whole reference): it plays its
    reference modulo its length (CC's periodic x_d), and its feedforward differentiates
    within one pass rather than across the jump where a pass ends and the next begins.
    """
    spec = dict(spec)
    if "model" in spec:
        spec["model"] = _model_json(ident, "model", spec["model"])
    if "tuning" in spec:
        # pid: tuned from its own model (which a PID does not keep); ff_pid: from tuning_model,
        # since its model is the feedforward's (XT 5.2 tunes on the sandwich, feeds forward the Hammerstein).
        source = spec.pop("model", None) if spec.get("type") == "pid" else _model_json(
            ident, "tuning_model", spec.pop("tuning_model", None))
        spec = apply_tuning(spec, source)
    compound = spec.get("type") == "compound"
    if compound and "model" in spec:
        spec = compound_linear_part(spec)
    elif compound and not {"k_over_T", "c_over_T", "m_over_T"} <= set(spec):
        raise ValueError("compound.model: a compound controller needs the stage's linear part: a second_order "
                         "model (an identification run's), or k_over_T, c_over_T and m_over_T")
    if spec.get("a_f") == TUNED:
        spec, choice = apply_filter_tuning(spec, reference_pass if reference_pass is not None else reference, tune)
        if notes is not None and choice is not None:
            notes["imc_filter"] = choice.to_dict()
    if spec.get("reference") == "auto":
        samples = reference_pass if compound and reference_pass is not None else reference
        spec["reference"] = [float(value) for value in samples]
    controller_from_json(spec)  # fail here, with the field, rather than on the stage
    return spec


def score(request: TrackingRequest, specs: dict[str, dict[str, Any]], passes: dict[str, np.ndarray],
          columns: dict[str, np.ndarray], start: int, fs: float) -> dict[str, dict[str, Any]]:
    """Per axis: the tracking metrics (of the last pass when repeated) and, for a compound controller,
    Theorem 1's certificate. ``start``: the first sample of the reference (after pre-positioning)."""
    metrics = {}
    for axis, axis_request in request.axes.items():
        reference, measured = columns[f"{axis}.reference"][start:], columns[f"{axis}.measured"][start:]
        repeat, pass_length = axis_request.repeat, len(passes[axis])
        if len(measured) != repeat * pass_length:
            raise ValueError(f"axes.{axis}: the stage recorded {len(measured)} of the {repeat * pass_length} "
                             "samples the reference has")
        if repeat == 1:
            axis_metrics = tracking_metrics(reference, measured, fs)
        else:
            each = per_pass_metrics(passes[axis], measured, fs)
            axis_metrics = {**each[-1], "passes": repeat, "scored_pass": repeat,
                            "per_pass_max_err_um": [p["max_err_um"] for p in each]}
        if specs[axis].get("type") == "compound":
            axis_metrics["certificate"] = record_certificate(
                specs[axis], reference, measured, columns[f"{axis}.applied"][start:], fs, pass_length=pass_length,
                command=columns[f"{axis}.command"][start:])
        metrics[axis] = axis_metrics
    return metrics


def partial_metrics(request: TrackingRequest, passes: dict[str, np.ndarray], columns: dict[str, np.ndarray],
                    start: int, fs: float) -> dict[str, dict[str, Any]]:
    """Per axis, :func:`tracking_metrics` over what an ended run recorded of its reference, flagged
    ``partial`` with the samples scored and the samples the reference has (an aborted or faulted run)."""
    metrics = {}
    for axis, axis_request in request.axes.items():
        reference, measured = columns[f"{axis}.reference"][start:], columns[f"{axis}.measured"][start:]
        expected = axis_request.repeat * len(passes[axis])
        figures: dict[str, Any] = {"partial": True, "samples": int(len(measured)), "of": int(expected)}
        try:
            figures.update(tracking_metrics(reference, measured, fs))
        except ValueError as error:  # too short to score (e.g. stopped within the first 10 ms)
            figures["note"] = str(error)
        metrics[axis] = figures
    return metrics


def _unclosed_record(error: StageError, prepositioned: bool) -> Recording:
    """The rows a stage sent before it went without closing its record (killed, or off the bus).

    Kept as a record that ended in a fault, so that it is stored and logged like any other.
    Its summary is this client's, not the stage's: no saturation counts, and where
    pre-positioning ended is unknown (then the rows are not scored; a run without
    pre-positioning is scored from its first row, as always). Re-raised if nothing came.
    """
    partial = getattr(error, "partial", None)
    if not partial:
        raise error
    n_samples = len(next(iter(partial.values())))
    # Pre-positioned: every row counts as pre-positioning (nothing is scored), since where it ended is unknown.
    summary = LoopSummary(n_samples=n_samples, saturated={}, fault=error.reply.message,
                          preposition_samples=n_samples if prepositioned else 0,
                          preposition_state="moving" if prepositioned else "none")
    return Recording(partial, summary)


def run_tracking(session: zenoh.Session, request: TrackingRequest, progress: Callable[[float, str], None],
                 owner: str, default_ident: str = "ident1",
                 on_chunk: ChunkSink | None = None, owner_alive: str | None = None) -> tuple[Recording, dict[str, Any]]:
    """Run ``request`` on its stage; ``on_chunk`` sees the recorded columns as they arrive.

    In the co-located placement the chunks are the stage's reply frames (every column). In
    the remote placement they are the client's rows as the loop goes (u(k) sent, y(k)
    received, r(k)), then, once the loop has closed, the stage-side columns (applied, the
    internal signals) of every row. A run that ended early (aborted, or the stage faulted)
    returns its record with ``result["ended"]`` saying how and metrics over what it
    recorded, flagged ``partial``.
    """
    stage = StageClient(session, request.stage)
    info = stage.info()
    passes = reference_passes(request, info)
    refs = {axis: np.tile(values, request.axes[axis].repeat) for axis, values in passes.items()}
    ident = IdentClient(session, request.ident or default_ident) if any(
        isinstance(a.controller.get(key), str) for a in request.axes.values() for key in ("model", "tuning_model")) else None
    notes: dict[str, dict[str, Any]] = {axis: {} for axis in request.axes}
    if any(a.controller.get("a_f") == TUNED for a in request.axes.values()):
        progress(0.02, "choosing the IMC filter on the model (21 simulations)")
    specs = {axis: resolve_controller(a.controller, refs[axis], ident, passes[axis], notes=notes[axis])
             for axis, a in request.axes.items()}
    preposition = {axis: float(refs[axis][0]) - a.initial_offset_um
                   for axis, a in request.axes.items()} if any(a.initial_offset_um for a in request.axes.values()) else None
    lease = stage.acquire(owner, owner_alive=owner_alive).lease  # the stage goes safe if this service dies
    try:
        # After the lease: a cancel that came before this raises here (nothing ran); one that
        # comes after it is an abort of this lease on the stage, which ends the loop even if
        # it has not begun yet.
        progress(0.1, f"running on {request.stage} ({request.placement})")
        if request.placement == "colocated":
            try:
                recording = stage.run_colocated(specs, refs, lease=lease, reset=info.simulated, preposition=preposition,
                                                chunk_samples=request.chunk_samples, on_chunk=on_chunk)
            except StageError as error:
                recording = _unclosed_record(error, preposition is not None)
        else:
            client_columns = ("command", "measured", "reference")
            try:
                recording = run_remote_loop(stage, specs, refs, lease=lease, reset=info.simulated,
                                            preposition=preposition, watchdog_ms=request.watchdog_ms,
                                            on_chunk=on_chunk)
            except StageError as error:
                recording = getattr(error, "recording", None)
                if recording is None:
                    raise
                # the stage faulted the loop (or its watchdog fired): its record is kept
            stage_side = {name: values for name, values in recording.columns.items()
                          if name.split(".", 1)[1] not in client_columns}
            if on_chunk is not None and stage_side and recording.summary.n_samples:
                on_chunk(stage_side, 0)
    finally:
        try:
            stage.release(lease)
        except StageError:  # released already (the stage restarted, or the lease expired): nothing to free
            pass
    summary = recording.summary
    start, fs = summary.preposition_samples, info.sample_rate
    result = {"summary": summary.model_dump(), "fs": fs,
              "preview": {axis: specs[axis].get("preview_samples", 0) for axis in specs}}
    if summary.fault or summary.aborted:
        result.update(ended="fault" if summary.fault else "aborted",
                      metrics=partial_metrics(request, passes, recording.columns, start, fs))
        return recording, result
    metrics = score(request, specs, passes, recording.columns, start, fs)
    for axis, axis_notes in notes.items():
        if "imc_filter" in axis_notes:  # what was chosen, and every candidate's score on the model
            metrics[axis]["imc_filter"] = axis_notes["imc_filter"]
    result.update(ended="succeeded", metrics=metrics)
    return recording, result
