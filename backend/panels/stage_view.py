"""The live 3D view of the XY stage: the platform moving with the measured position, and the
reference and measured trajectories as lines, fed by the run manager's events.

The view follows one run at a time: the newest run that started (or, failing a state
event, the run whose samples arrive). Positions come in µm (the ``x.measured`` /
``y.measured`` / ``x.reference`` / ``y.reference`` columns of a ``samples`` event,
docs/rest.md); a run on axis x alone moves the platform along X with Y at zero.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
import viser

from piezolab.plants.base import OUTPUT_RANGE

# One scene unit is 10 µm: the xt-stage's 50 µm stroke spans 5 units.
UM_PER_SCENE_UNIT = 10.0
PLATFORM_SIZE = (0.8, 0.8, 0.15)  # scene units
TRACE_HEIGHT = PLATFORM_SIZE[2] + 0.01  # lines drawn just above the platform's top, so they stay visible
MAX_TRACE_POINTS = 4000  # per line; more is not visible at this scale and keeps each update small
MIN_RENDER_INTERVAL_S = 0.05  # at most ~20 scene updates per second while samples stream in
TERMINAL_STATES = {"succeeded", "failed", "aborted", "interrupted"}
REFERENCE_COLOR = (40, 110, 220)
MEASURED_COLOR = (235, 120, 20)
# A line with no trajectory yet: one zero-length segment (it draws nothing; viser wants a segment).
_NO_SEGMENT = np.zeros((1, 2, 3), np.float32)


class TrajectoryTrace:
    """An XY trajectory (µm) kept to at most ``max_points`` points.

    When full it keeps every second point and takes every second incoming sample from then
    on, so a long run is shown evenly decimated from its start instead of cut.
    """

    def __init__(self, max_points: int = MAX_TRACE_POINTS) -> None:
        if max_points < 2:
            raise ValueError(f"max_points = {max_points}: a trajectory needs at least 2 points")
        self.max_points = max_points
        self.stride = 1
        self._seen = 0  # samples offered so far; the kept ones are those with index % stride == 0
        self._points = np.empty((0, 2))

    def extend(self, x: Sequence[float], y: Sequence[float]) -> None:
        incoming = np.column_stack([np.asarray(x, float), np.asarray(y, float)])
        first = -self._seen % self.stride
        self._seen += len(incoming)
        self._points = np.concatenate([self._points, incoming[first::self.stride]])
        while len(self._points) > self.max_points:
            self._points = self._points[::2]
            self.stride *= 2

    @property
    def points(self) -> np.ndarray:
        return self._points

    def segments(self, height: float) -> np.ndarray:
        """Consecutive points as line segments in scene units, shape (N - 1, 2, 3)."""
        xyz = np.column_stack([self._points / UM_PER_SCENE_UNIT, np.full(len(self._points), height)])
        return np.stack([xyz[:-1], xyz[1:]], axis=1).astype(np.float32)


def xy_columns(columns: Mapping[str, Sequence[float]], quantity: str) -> tuple[np.ndarray, np.ndarray] | None:
    """``x.<quantity>`` and ``y.<quantity>`` of a samples event (a missing axis reads as zero), or None."""
    x, y = columns.get(f"x.{quantity}"), columns.get(f"y.{quantity}")
    if x is None and y is None:
        return None
    length = len(x if x is not None else y)
    return (np.asarray(x, float) if x is not None else np.zeros(length),
            np.asarray(y, float) if y is not None else np.zeros(length))


class StageView:
    """The scene of the XY stage in ``server``; ``handle_event`` takes the run manager's events."""

    def __init__(self, server: viser.ViserServer, *, min_render_interval_s: float = MIN_RENDER_INTERVAL_S) -> None:
        self._server = server
        self._min_render_interval_s = min_render_interval_s
        self._lock = threading.Lock()
        self._run_id: str | None = None
        self._run: Mapping[str, Any] | None = None  # the followed run's latest public dict
        self._held_back = False  # samples arrived that the throttle has not drawn yet
        self._last_render = -np.inf
        self._reference = TrajectoryTrace()
        self._measured = TrajectoryTrace()
        scene = server.scene
        stroke = (OUTPUT_RANGE[1] - OUTPUT_RANGE[0]) / UM_PER_SCENE_UNIT
        centre = (OUTPUT_RANGE[0] / UM_PER_SCENE_UNIT + stroke / 2,) * 2
        server.initial_camera.position = (centre[0], centre[1] - 1.3 * stroke, 1.0 * stroke)
        server.initial_camera.look_at = (*centre, 0.0)
        scene.add_grid("/stage/travel", width=stroke, height=stroke, cell_size=1.0, position=(*centre, 0.0))
        scene.add_label("/stage/x_axis_label", "X (10 µm per cell)", position=(stroke + 0.3, 0.0, 0.0))
        scene.add_label("/stage/y_axis_label", "Y", position=(0.0, stroke + 0.3, 0.0))
        self.platform = scene.add_box("/stage/platform", color=(170, 170, 180), dimensions=PLATFORM_SIZE,
                                      opacity=0.7, position=(0.0, 0.0, PLATFORM_SIZE[2] / 2))
        self.reference_line = scene.add_line_segments("/stage/reference", _NO_SEGMENT, REFERENCE_COLOR, thickness=0.02)
        self.measured_line = scene.add_line_segments("/stage/measured", _NO_SEGMENT, MEASURED_COLOR, thickness=0.02)
        self.caption = server.gui.add_markdown(self._caption(None))

    @staticmethod
    def _caption(run: Mapping[str, Any] | None, run_id: str | None = None, progress: str = "") -> str:
        legend = "Blue: reference · orange: measured · grey box: the platform at the measured position."
        if run is None and run_id is None:
            return f"**XY stage (3D view)**: no run yet. {legend}"
        if run is None:
            return f"**XY stage (3D view)**: run `{run_id}`{progress}. {legend}"
        return (f"**XY stage (3D view)**: run `{run['id']}` ({run.get('kind', '?')} on {run.get('stage', '?')}), "
                f"{run.get('status', '?')}{progress}. {legend}")

    def handle_event(self, event: Mapping[str, Any]) -> None:
        """One event of ``RunManager.subscribe``; called from the manager's worker threads."""
        with self._lock:
            kind = event.get("type")
            if kind == "state":
                self._on_state(event["run"])
            elif kind == "samples":
                self._on_samples(event)
            elif kind == "progress" and event.get("run_id") == self._run_id:
                self._on_progress(event)

    def _follow(self, run_id: str) -> None:
        self._run_id, self._run = run_id, None
        self._reference, self._measured = TrajectoryTrace(), TrajectoryTrace()
        self._render()

    def _on_state(self, run: Mapping[str, Any]) -> None:
        if run.get("status") == "running" and run["id"] != self._run_id:
            self._follow(run["id"])
        if run["id"] == self._run_id:
            self._run = run
            self.caption.content = self._caption(run)
            if run.get("status") in TERMINAL_STATES:
                self._render()  # whatever the throttle held back

    def _on_progress(self, event: Mapping[str, Any]) -> None:
        progress = f", {100 * float(event.get('progress') or 0):.0f} %"
        if event.get("message"):
            progress += f" ({event['message']})"
        self.caption.content = self._caption(self._run, self._run_id, progress)
        if self._held_back:  # samples stopped (e.g. the run is identifying now): draw what the throttle kept
            self._render()

    def _on_samples(self, event: Mapping[str, Any]) -> None:
        if event["run_id"] != self._run_id:
            self._follow(event["run_id"])
            self.caption.content = self._caption(None, event["run_id"])
        columns = event.get("columns", {})
        for trace, quantity in ((self._reference, "reference"), (self._measured, "measured")):
            xy = xy_columns(columns, quantity)
            if xy is not None:
                trace.extend(*xy)
        self._held_back = True
        if time.monotonic() - self._last_render >= self._min_render_interval_s:
            self._render()

    def _render(self) -> None:
        measured = self._measured.points
        with self._server.atomic():  # the platform and both lines change together in the browser
            if len(measured):
                x_um, y_um = measured[-1]
                self.platform.position = (x_um / UM_PER_SCENE_UNIT, y_um / UM_PER_SCENE_UNIT, PLATFORM_SIZE[2] / 2)
            for line, trace in ((self.reference_line, self._reference), (self.measured_line, self._measured)):
                line.points = trace.segments(TRACE_HEIGHT) if len(trace.points) >= 2 else _NO_SEGMENT
        self._last_render = time.monotonic()
        self._held_back = False
