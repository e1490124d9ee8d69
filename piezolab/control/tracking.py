"""Tracking experiments in simulation: pre-positioning, then the reference (PLANT.md).

A run with an initial offset first brings each controlled axis to r(0) − offset with the
same controller on that constant target and holds it there until every axis has been
within ±``band_um`` for ``hold_s`` (measured output, consecutive samples); then the
reference starts at k = 0. The pre-positioning samples are recorded, not scored.

The loop, for all axes together (axes without a controller hold 0 V)::

    y = plant.measure(); u[axis] = controller.step(y[axis], r[axis]); plant.run(u[None, :])

:class:`PrePositioner` is the state machine alone — targets, band, hold, time-out —
independent of any plant; :class:`LoopRows` is the loop's per-sample logic around it
(pre-positioning, the reference's start, the controllers' steps), written once and run by
:func:`run_tracking`, the stage executor's Python loop and the remote client's Python loop
(the compiled loops run the same logic in numba). Controllers
that preview a stored reference (IMC, ff-PID) are switched with their optional
``hold()`` (pre-positioning: r is held constant) and ``start_reference()`` (the reference
begins) methods; controllers without them (PID) just see the r passed to ``step``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Mapping, Sequence

import numpy as np

__all__ = ["LoopRows", "PrePositioner", "TrackingRecord", "begin_reference", "begin_hold", "run_tracking"]

SIGNALS = ("reference", "command", "applied", "measured", "position", "true")


class PrePositioner:
    """Per-axis settle detection on a constant target; feed it y(k) once per sample.

    ``update(measured)`` returns True when pre-positioning is over at this instant —
    every axis has been within ±``band_um`` of its target for the last ``hold_samples``
    samples (this one included): ``state`` "settled"; or ``max_samples`` samples have
    been spent: "timeout". Then no pre-positioning command is sent for this instant:
    the reference starts here. ``samples`` counts the pre-positioning samples so far.
    """

    __slots__ = ("targets", "band_um", "hold_samples", "max_samples", "samples", "state", "_in_band")

    def __init__(self, targets: Sequence[float], *, band_um: float = 0.01, hold_samples: int = 30,
                 max_samples: int = 15000) -> None:
        self.targets = np.array(targets, dtype=np.float64).reshape(-1)
        if not np.all(np.isfinite(self.targets)):
            raise ValueError(f"PrePositioner.targets: must be finite, got {targets!r}")
        if not band_um > 0:
            raise ValueError(f"PrePositioner.band_um: must be > 0, got {band_um!r}")
        if int(hold_samples) != hold_samples or hold_samples < 1:
            raise ValueError(f"PrePositioner.hold_samples: must be an integer >= 1, got {hold_samples!r}")
        if int(max_samples) != max_samples or max_samples < 0:
            raise ValueError(f"PrePositioner.max_samples: must be an integer >= 0, got {max_samples!r}")
        self.band_um, self.hold_samples, self.max_samples = float(band_um), int(hold_samples), int(max_samples)
        self._in_band = np.zeros(len(self.targets), dtype=np.int64)
        self.samples = 0
        self.state = "moving"

    @property
    def done(self) -> bool:
        return self.state != "moving"

    def update(self, measured) -> bool:
        if self.done:
            return True
        inside = np.abs(np.asarray(measured, dtype=np.float64) - self.targets) <= self.band_um
        self._in_band = np.where(inside, self._in_band + 1, 0)
        if np.all(self._in_band >= self.hold_samples):
            self.state = "settled"
        elif self.samples >= self.max_samples:
            self.state = "timeout"
        else:
            self.samples += 1
            return False
        return True


def begin_hold(controller) -> None:
    """Put a previewing controller into hold mode (no-op for the others)."""
    hold = getattr(controller, "hold", None)
    if callable(hold):
        hold()


def begin_reference(controller) -> None:
    """Start a previewing controller's stored reference at its sample 0 (no-op for the others)."""
    start = getattr(controller, "start_reference", None)
    if callable(start) and getattr(controller, "reference", None) is not None:
        start()


class LoopRows:
    """The per-sample logic of a closed loop, written once: pre-positioning, the reference's start, the controllers.

    ``controllers``, one per loop axis (``step``; the optional ``hold`` / ``start_reference``),
    follow ``reference`` ((n, n_loop) µm) after pre-positioning with ``preposition`` (a
    :class:`PrePositioner`, or None: the reference from the first sample). Every runner's
    loop is::

        while not rows.done:
            r, u = rows.commands(y(k) of the loop axes)   # measure → step
            apply u (and record r, u, …)                  # the runner's own: plant, stage, bus
            rows.advance()

    :meth:`commands`: while holding, the :class:`PrePositioner` update first (settled or
    timed out: this instant is k = 0, nothing is held), r = its targets; at k = 0 the
    controllers start their stored references (:func:`begin_reference`); else r =
    ``reference[k]``; then u_c = step(y_c, r_c). A controller's fault (an
    :class:`ArithmeticError`, the Controller protocol's) propagates, :attr:`axis` says
    whose. :func:`run_tracking`, the stage executor's Python loop and the remote client's
    Python loop run it; the compiled loops run the same logic in numba
    (:func:`piezolab.control._compiled._row_commands`).
    """

    __slots__ = ("controllers", "preposition", "holding", "k", "axis", "_steps", "_rows", "_targets")

    def __init__(self, controllers: Sequence[Any], reference, preposition: PrePositioner | None = None) -> None:
        self.controllers = list(controllers)
        n_loop = len(self.controllers)
        self._rows = np.asarray(reference, dtype=np.float64).reshape(-1, n_loop).tolist()  # floats for the steps
        self._steps = [controller.step for controller in self.controllers]
        self.preposition = preposition
        self.holding = preposition is not None
        self._targets = preposition.targets.tolist() if preposition is not None else None
        self.k = 0  # the reference's next sample
        self.axis = -1  # the loop axis being stepped (whose controller a fault is)
        if self.holding:
            for controller in self.controllers:
                begin_hold(controller)

    @property
    def done(self) -> bool:
        return self.k >= len(self._rows)

    def commands(self, y) -> tuple[list[float], list[float]]:
        """(r(k), u(k)) of the loop axes for ``y`` = y(k) of the loop axes."""
        if self.holding and self.preposition.update(y):
            self.holding = False  # settled (or timed out): this instant is k = 0
        if self.k == 0 and not self.holding:
            for controller in self.controllers:
                begin_reference(controller)
        r = self._targets if self.holding else self._rows[self.k]
        u = []
        for c, step in enumerate(self._steps):
            self.axis = c
            u.append(step(float(y[c]), r[c]))
        return r, u

    def advance(self) -> None:
        """The row was applied: the next sample (the reference moves on unless pre-positioning)."""
        if not self.holding:
            self.k += 1


@dataclass
class TrackingRecord:
    """One tracking run: ``columns["<axis>.<signal>"]`` over pre-positioning and tracking.

    Signals: reference (the pre-positioning target, then r), command (what the
    controller returned, V), applied (clamped, quantised, V), measured and position
    (noise-free, simulation only) in µm, and true: the sensor's noise-free reading (the
    plant's ``sensor_true`` where its sensor has a gain or an offset, else the position),
    what a settling band tighter than the sensor's noise is judged on. Scoring starts at row ``start``
    (= ``preposition_samples``).
    """

    columns: dict[str, np.ndarray]
    axes: tuple[str, ...]
    controlled: tuple[str, ...]
    start: int
    preposition_samples: int
    preposition_state: str  # "settled", "timeout" or "none" (no offset)
    fs: float
    spec: dict[str, Any] = field(default_factory=dict)

    def scored(self, axis: str, signal: str) -> np.ndarray:
        """The column from the start of the reference on."""
        return self.columns[f"{axis}.{signal}"][self.start:]

    @property
    def n_samples(self) -> int:
        return len(next(iter(self.columns.values()))) if self.columns else 0


def run_tracking(plant, controllers: Mapping[str, Any], references: Mapping[str, np.ndarray], *,
                 initial_offset_um: float | None = 3.0, band_um: float = 0.01, hold_s: float = 1e-3,
                 max_preposition_s: float = 0.5) -> TrackingRecord:
    """Run ``controllers`` (axis → controller) on ``plant`` tracking ``references`` (axis → µm).

    The plant is used from its current state (a fresh plant is at rest); each controller
    is reset first. ``initial_offset_um`` None (or 0 with nothing to settle) skips
    pre-positioning; otherwise each axis is brought to r(0) − offset and held until
    settled (``band_um``, ``hold_s``) or ``max_preposition_s`` has passed.
    """
    axes = tuple(plant.axes)
    controlled = tuple(controllers)
    unknown = [a for a in controlled if a not in axes]
    if unknown:
        raise ValueError(f"controllers: unknown axes {unknown}; the plant has {list(axes)}")
    missing = [a for a in controlled if a not in references]
    if missing:
        raise ValueError(f"references: no reference for the controlled axes {missing}")
    refs = {a: np.asarray(references[a], dtype=np.float64) for a in controlled}
    lengths = {len(r) for r in refs.values()}
    if len(lengths) > 1 or 0 in lengths or any(r.ndim != 1 for r in refs.values()):
        raise ValueError(f"references: 1-D arrays of one common, non-zero length are required, got {sorted(lengths)}")
    n = lengths.pop() if lengths else 0
    fs = float(plant.fs)
    index = [axes.index(a) for a in controlled]
    for a in controlled:
        controllers[a].reset()

    pre = None
    if initial_offset_um is not None:
        targets = [float(refs[a][0]) - float(initial_offset_um) for a in controlled]
        pre = PrePositioner(targets, band_um=band_um, hold_samples=max(1, round(hold_s * fs)),
                            max_samples=round(max_preposition_s * fs))
    reference = np.column_stack([refs[a] for a in controlled]) if controlled else np.zeros((n, 0))
    rows = LoopRows([controllers[a] for a in controlled], reference, pre)
    capacity = n + (pre.max_samples + 1 if pre is not None else 0)
    cols = {f"{a}.{s}": np.zeros(capacity) for a in axes for s in SIGNALS}
    views = [[cols[f"{a}.{s}"] for s in SIGNALS] for a in axes]
    u = np.zeros((1, len(axes)))
    row = 0
    true_signal = "sensor_true" if "sensor_true" in getattr(plant, "internal_signals", ()) else "position"
    true_names = [f"{a}.{true_signal}" for a in axes]
    while not rows.done:
        r, commands = rows.commands(plant.measure()[index])
        u[0, index] = commands
        record = plant.run(u).columns
        for i, a in enumerate(axes):
            v = views[i]
            v[1][row] = record[f"{a}.command"][0]
            v[2][row] = record[f"{a}.applied"][0]
            v[3][row] = record[f"{a}.measured"][0]
            v[4][row] = record[f"{a}.position"][0]
            v[5][row] = record[true_names[i]][0]
        for j, i in enumerate(index):
            views[i][0][row] = r[j]
        row += 1
        rows.advance()
    start = pre.samples if pre is not None else 0  # the rows recorded while pre-positioning
    cols = {name: values[:row].copy() for name, values in cols.items()}
    spec = {"plant": getattr(plant, "name", type(plant).__name__), "seed": getattr(plant, "seed", None),
            "initial_offset_um": initial_offset_um, "band_um": band_um, "hold_s": hold_s,
            "max_preposition_s": max_preposition_s,
            "controllers": {a: controllers[a].to_json()["type"] for a in controlled},
            "preview_samples": {a: int(getattr(controllers[a], "preview_samples", 0)) for a in controlled}}
    return TrackingRecord(cols, axes, controlled, start, start, pre.state if pre is not None else "none", fs, spec)
