"""The signal-design panel: pick a signal type, edit its parameters, see the preview and the
validation messages, and launch a run with it.

Controls come from the signal type's schema (``schema_form.py``); every edit re-designs the
signal with :func:`piezolab.signals.design`, the function ``POST /api/signals/preview`` and
the run manager call, so the panel shows the same errors (field, message, limit). The
preview uses the xt-stage's sample rate and rated ranges (PLANT.md); the run manager checks
the signal again against the chosen stage when the run is submitted. Launch hands the spec
(``run_specs.py``) to ``RunManager.submit``, the code path behind ``POST /api/runs``.

Launching is off whenever the REST API asks for a bearer token (beyond loopback, or
``api_auth = "token"``), since viser has no login (its GUI state is shared by every connected browser,
so a token typed into it would reach them all). The panel still designs and previews.
"""

from __future__ import annotations

import math
import threading
from collections.abc import Iterable, Mapping
from typing import Any, Protocol

import numpy as np
import viser

from backend.auth import auth_required
from backend.config import BackendSettings
from backend.errors import ApiError
from backend.panels.launch_guard import connection_headers, launch_refusal
from backend.panels.run_specs import LaunchRefused, describe_launch, launch_spec, newest_sandwich_model
from backend.panels.schema_form import ControlSpec, control_specs, params_from_values
from backend.security import allowed_hosts
from piezolab.plants.base import INPUT_RANGE, OUTPUT_RANGE
from piezolab.signals import DEFAULT_FS, DesignedSignal, SignalValidationError, design, signal_schemas

# Without a stage on hand, the xt-stage's rated ranges: commands in V, references in µm.
PREVIEW_RANGES = {"command": INPUT_RANGE, "reference": OUTPUT_RANGE}
PREVIEW_POINTS = 2000  # like POST /api/signals/preview's default max_points
FIRST_TYPE = "degenerated"  # step 1 of the paper's procedure: where an operator starts

# Labels a person (and the panel test) finds the controls by.
TYPE_LABEL = "Signal type"
STAGE_LABEL = "Stage"
LAUNCH_LABEL = "Launch run"
PARAMETERS_LABEL = "Parameters"
LAUNCH_OFF_BEYOND_LOOPBACK = ("launching from the panels is off while the REST API asks for a token "
                              "(the panels have no login); launch from the console with the API token.")


class RunSubmitter(Protocol):
    def submit(self, spec: dict, *, batch: str | None = None) -> dict: ...
    def list(self, *, status=None, kind=None, stage=None, batch=None) -> list[dict]: ...


def format_errors(error: SignalValidationError | ApiError) -> str:
    """Validation errors as a markdown list, each naming its field and, where there is one, the limit."""
    if isinstance(error, SignalValidationError):
        items = [(e.field, e.message, e.limit) for e in error.errors]
    else:
        items = [(f.field, f.message, f.limit) for f in error.fields] or [("", error.message, None)]
    lines = []
    for field, message, limit in items:
        where = f"**{field}**: " if field else ""
        bound = f" (limit: {limit})" if limit is not None and str(limit) not in message else ""
        lines.append(f"- {where}{message}{bound}")
    return "\n".join(lines)


def decimated_preview(signal: DesignedSignal, max_points: int = PREVIEW_POINTS) -> tuple[np.ndarray, np.ndarray]:
    """(time in s, value) of every ``ceil(n / max_points)``-th sample, as the REST preview decimates."""
    step = max(1, math.ceil(len(signal.samples) / max_points))
    k = np.arange(0, len(signal.samples), step)
    return k / signal.fs, np.asarray(signal.samples[::step], float)


class SignalDesignPanel:
    """The panel's widgets in ``server.gui`` (inside the caller's container) and what they do."""

    def __init__(self, server: viser.ViserServer, settings: BackendSettings, runs: RunSubmitter) -> None:
        self._gui = server.gui
        self._server = server
        self._settings = settings
        self._runs = runs
        self._schemas = signal_schemas()
        self._lock = threading.RLock()  # viser runs callbacks on a thread pool, several at once
        self._controls: dict[str, Any] = {}
        self._specs: list[ControlSpec] = []
        self._signal: DesignedSignal | None = None
        self.launch_allowed = not auth_required(settings)
        gui = self._gui
        self.container = gui.add_folder("Signal design")
        with self.container:
            self.type_dropdown = gui.add_dropdown(TYPE_LABEL, tuple(self._schemas), initial_value=FIRST_TYPE,
                                                  order=1)
            self.stage_dropdown = gui.add_dropdown(STAGE_LABEL, (settings.stage_id,),
                                                   initial_value=settings.stage_id, order=2,
                                                   hint="Stage the launched run goes to")
            self.description = gui.add_markdown("", order=3)
            self._parameters = gui.add_folder(PARAMETERS_LABEL, order=4)
            self.preview = gui.add_uplot(
                (np.zeros(2), np.zeros(2)), ({"label": "t (s)"}, {"label": "value", "stroke": "#eb7814", "width": 1.5}),
                title="Preview", scales={"x": {"time": False}}, aspect=1.6, order=5)
            self.validation = gui.add_markdown("", order=6)
            self.launch_note = gui.add_markdown("", order=7)
            self.launch_button = gui.add_button(LAUNCH_LABEL, color="green", order=8)
            self.launch_status = gui.add_markdown("", order=9)
        self.type_dropdown.on_update(lambda _: self.select_type(self.type_dropdown.value))
        self.launch_button.on_click(lambda event: self.launch(client_id=event.client_id))
        self.add_stages(run.get("stage") for run in runs.list())
        self.select_type(FIRST_TYPE)

    # --- signal type and its controls ----------------------------------------------------

    def select_type(self, signal_type: str) -> None:
        """Rebuild the parameter controls for ``signal_type`` (the paper's defaults) and re-design."""
        schema = self._schemas[signal_type]
        with self._lock:
            self._specs = control_specs(schema)
            self._parameters.remove()
            with self.container:
                self._parameters = self._gui.add_folder(PARAMETERS_LABEL, order=4)
            with self._parameters:
                self._controls = {spec.name: self._add_control(spec) for spec in self._specs}
            quantity, unit = schema["x-quantity"], schema["x-unit"]
            low, high = PREVIEW_RANGES[quantity]
            self.description.content = (f"{schema.get('description', '')}\n\n"
                                         f"A {quantity} in {unit}, previewed at {DEFAULT_FS / 1000:g} kHz "
                                         f"within the xt-stage's {low:g}–{high:g} {unit}.")
            self.launch_note.content = describe_launch(signal_type, quantity) + (
                "" if self.launch_allowed else f"\n\n{LAUNCH_OFF_BEYOND_LOOPBACK}")
            self.launch_status.content = ""
            self.redesign()

    def _add_control(self, spec: ControlSpec) -> Any:
        if spec.kind == "slider":
            handle = self._gui.add_slider(spec.label, spec.minimum, spec.maximum, spec.step, spec.initial,
                                          hint=spec.hint)
        else:
            handle = self._gui.add_number(spec.label, spec.initial, min=spec.minimum, max=spec.maximum,
                                          step=spec.step, hint=spec.hint)
            if spec.decimals is not None and spec.decimals > handle.precision:
                handle.precision = spec.decimals  # viser's default keeps only the initial value's decimals
        handle.on_update(lambda _: self.redesign())
        return handle

    # --- design, preview, validation ----------------------------------------------------

    def current_params(self) -> dict[str, float | int]:
        with self._lock:
            return params_from_values(self._specs, {name: handle.value for name, handle in self._controls.items()})

    def redesign(self) -> DesignedSignal | None:
        """Design the signal from the controls; preview it, or show why it is invalid and disable launch."""
        with self._lock:
            signal_type = self.type_dropdown.value
            quantity = self._schemas[signal_type]["x-quantity"]
            try:
                signal = design(signal_type, self.current_params(), DEFAULT_FS,
                                value_range=PREVIEW_RANGES[quantity], max_samples=self._settings.max_samples)
            except SignalValidationError as error:
                self._signal = None
                self.validation.content = "**Invalid signal**, not launchable:\n\n" + format_errors(error)
                self.preview.title = "Preview (last valid design)"
                self.launch_button.disabled = True
                return None
            self._signal = signal
            t, values = decimated_preview(signal)
            self.preview.data = (t, values)
            self.preview.series = ({"label": "t (s)"},
                                   {"label": f"{signal.quantity} ({signal.unit})", "stroke": "#eb7814", "width": 1.5})
            self.preview.title = (f"Preview: {len(signal.samples)} samples, {len(signal.samples) / signal.fs:.4g} s, "
                                  f"{float(signal.samples.min()):.4g} to {float(signal.samples.max()):.4g} {signal.unit}")
            warnings = "".join(f"\n- {warning}" for warning in signal.warnings)
            self.validation.content = "Valid." + (f" Warnings:{warnings}" if warnings else "")
            self.launch_button.disabled = not self.launch_allowed
            return signal

    # --- stages and launch ---------------------------------------------------------------

    def add_stages(self, stages: Iterable[str | None]) -> None:
        """Offer these stages too in the stage dropdown (seen in runs; the configured stage is always there)."""
        with self._lock:
            known = list(self.stage_dropdown.options)
            new = [stage for stage in stages if stage and stage not in known]
            if new:
                self.stage_dropdown.options = tuple(known + sorted(set(new)))

    def handle_event(self, event: Mapping[str, Any]) -> None:
        """Run manager event: a run on a stage the dropdown lacks adds that stage."""
        if event.get("type") == "state":
            self.add_stages([event["run"].get("stage")])

    def launch(self, client_id: int | None = None) -> dict | None:
        """Queue a run with the designed signal; show its id, or why it was refused.

        ``client_id``: the viser client whose click this is; its connection must come from a
        page of this stack (launch_guard.py). None: called in-process, not from a page.
        """
        with self._lock:  # what is designed now; the submission itself runs without the lock
            signal, stage = self._signal, self.stage_dropdown.value
        if not self.launch_allowed:
            self.launch_status.content = f"Nothing launched: {LAUNCH_OFF_BEYOND_LOOPBACK}"
            return None
        if client_id is not None:
            refusal = launch_refusal(connection_headers(self._server, client_id), allowed_hosts(self._settings))
            if refusal is not None:
                self.launch_status.content = f"Nothing launched: {refusal}"
                return None
        if signal is None:
            self.launch_status.content = "Nothing launched: the signal is invalid (see above)."
            return None
        self.launch_status.content = f"Submitting to {stage}…"
        try:
            spec = launch_spec(signal.type, signal.quantity, signal.params.model_dump(), stage,
                               sandwich_model=self._sandwich_model(signal.quantity, stage))
            # The manager asks the stage for its info and checks the signal against its ranges:
            # up to a few seconds, during which the design stays editable.
            run = self._runs.submit(spec)
        except LaunchRefused as refused:
            self.launch_status.content = f"**Not launched**: {refused}"
            return None
        except ApiError as error:
            self.launch_status.content = (f"**Not launched** ({error.status_code} {error.code}):\n\n"
                                          + format_errors(error))
            return None
        self.launch_status.content = (f"Queued {run.get('kind', spec['kind'])} run `{run['id']}` on "
                                      f"{stage}: {run.get('status', 'queued')}. Follow it in the console's "
                                      "Runs page and in the 3D view below.")
        return run

    def _sandwich_model(self, quantity: str, stage: str) -> str | None:
        if quantity != "reference":
            return None
        return newest_sandwich_model(self._runs.list(status="succeeded", kind="identification", stage=stage))
