"""The stage's executor: open-loop playback, co-located closed loops, lockstep remote loops.

All three paths end in the same two driver calls (``measure`` / ``apply``), after the
:class:`~services.stage.safety.CommandGuard`, so a trajectory is the same bit for bit
whichever path produced it (DESIGN.md, "Roles and where the 30 kHz loop runs"). The one
exception keeps that promise by construction: on a simulated stage a co-located loop
runs compiled (:class:`~piezolab.control.compiled.CompiledLoop`: the plant's kernel, the
same clamp and the controllers' kernels in one numba loop), checked bit for bit against
the Python loop by tests/unit/test_compiled_loop.py.

The executor is transport-free: the service feeds it decoded requests and passes
callbacks that publish telemetry and progress.
"""

from __future__ import annotations

import logging
import queue
import secrets
import threading
import time
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from piezolab.control import Controller
from piezolab.control._compiled import COMMAND_FAULT, CONTROLLER_FAULT
from piezolab.control.compiled import (LOOP_STOPPED, STOP_CHECK_SAMPLES, CompiledLoop, CompiledRow, compiled_form,
                                       plant_kind, warm_up, warm_up_steps)
from piezolab.control.tracking import LoopRows, PrePositioner, begin_hold
from services.stage.driver import StageDriver
from services.stage.safety import CommandFault, CommandGuard

log = logging.getLogger("piezolab.stage")

Columns = dict[str, np.ndarray]
BlockSink = Callable[[Columns, int], None]
# A compiled co-located loop hands out its record (telemetry, chunks) between blocks of this
# many samples (67 ms of stage time at 30 kHz; a few ms of wall time). A stop does not wait
# for the block's end: the kernel looks for one every STOP_CHECK_SAMPLES samples (1 ms).
COMPILED_BLOCK_SAMPLES = 2000


class Busy(RuntimeError):
    """Another operation is running on this stage."""


class Faulted(RuntimeError):
    """The operation ended in a fault; the stage went to its safe state."""


class Aborted(RuntimeError):
    """The operation was aborted; the stage went to its safe state."""


@dataclass
class Outcome:
    """How an operation ended (also sent as the summary of its last frame)."""

    n_samples: int
    saturated: dict[str, int]
    fault: str | None = None
    aborted: bool = False
    safe_ramp_samples: int = 0
    preposition_samples: int = 0
    preposition_state: str = "none"
    stop_requested_at: int | None = None  # rows recorded when the abort reached the loop (None: none came)


@dataclass
class RemoteLoop:
    """State of a lockstep loop driven one message per sample by a remote controller."""

    token: str
    axes_index: list[int]
    watchdog_s: float
    recorder: "Recorder"
    saturated: dict[str, int]
    last_command: float = field(default_factory=time.monotonic)
    closed: bool = False
    fault: str | None = None
    outcome: Outcome | None = None
    compiled: CompiledRow | None = None  # on a simulated stage: the step's check-clamp-apply-record, compiled
    counted: np.ndarray | None = None  # the compiled step's clamped samples per axis, as last counted
    steps_seen: int = 0  # the compiled row's step counter at the watchdog's last check


class Recorder:
    """Collects per-sample rows into growing column arrays (amortised doubling)."""

    def __init__(self, names: list[str], capacity: int = 4096) -> None:
        self.names = names
        self._data = np.empty((len(names), max(capacity, 1)))
        self.length = 0

    @property
    def buffer(self) -> np.ndarray:
        """The (n_names, capacity) storage; a compiled loop writes columns ``length…`` in place."""
        return self._data

    def reserve(self, n: int) -> None:
        """Make room for ``n`` more rows."""
        while self.length + n > self._data.shape[1]:
            self._data = np.concatenate([self._data, np.empty_like(self._data)], axis=1)

    def append(self, values: list[float]) -> None:
        self.reserve(1)
        self._data[:, self.length] = values
        self.length += 1

    def columns(self, start: int = 0, stop: int | None = None) -> Columns:
        """Rows start…stop as views: recorded rows are never written again (growing copies them)."""
        stop = self.length if stop is None else stop
        data = self._data
        return {name: data[i, start:stop] for i, name in enumerate(self.names)}


def prepare_executor(driver, compiled_loops: bool = True) -> None:
    """Compile now (or load from numba's cache), before the service says it is ready, not
    inside the first loop: the compiled loop's kernels on a simulated stage, and whatever the
    driver, the controllers' Python steps (a loop with a compound controller is stepped from
    Python, its PID, IMC or ff-PID axes through their kernels). A spare stage calls it before
    it stands by (stack/standby.py); done twice, the second is instant."""
    plant = getattr(driver, "compiled_plant", None)
    if compiled_loops and plant_kind(plant) is not None:
        warm_up(type(plant))
    warm_up_steps()


class _RecordStream:
    """Hands a growing loop record out as telemetry blocks and reply chunks.

    Both co-located loops call :meth:`emit` after each step (a sample, or a compiled
    block): every telemetry frame holds whole blocks of ``telemetry_block`` rows (all that
    are complete: one after a sample, 66 after a compiled block of 2,000 rows, handed out
    as one piece rather than 66 small ones, which cost the loop thread GIL time that a stop
    then waits behind) and every chunk ``chunk_samples`` rows, whichever loop recorded
    them; :meth:`finish` sends the rest.
    With ``background`` the telemetry frames are published from a thread of their own,
    in order, while the loop goes on (a compiled block runs without the GIL, so on a
    second core publishing no longer adds to the loop's time); :meth:`finish` waits for
    the last of them. Blocks that wait for that thread go out together, as one frame of
    consecutive whole blocks: a simulated stage records far faster than real time (a
    300,000-sample XY loop queued 10,000 frames of 30 rows, 1.3 s of the stage's CPU), while
    a stage in real time has one block waiting at most and keeps one frame per block.
    """

    def __init__(self, recorder: Recorder, telemetry_block: int, chunk_samples: int, on_chunk: BlockSink,
                 on_telemetry: BlockSink, on_progress: Callable[[int], None]) -> None:
        self.recorder = recorder
        self.telemetry_block, self.chunk_samples = telemetry_block, chunk_samples
        self.on_chunk, self.on_telemetry, self.on_progress = on_chunk, on_telemetry, on_progress
        self.published = self.sent = 0
        self._queue: queue.SimpleQueue | None = None
        self._publisher: threading.Thread | None = None

    def publish_in_background(self) -> None:
        self._queue = queue.SimpleQueue()
        self._publisher = threading.Thread(target=self._publish_queued, name="loop-telemetry", daemon=True)
        self._publisher.start()

    def _publish_queued(self) -> None:
        finished = False
        while not finished:
            waiting = [self._queue.get()]
            while True:  # everything else already queued joins it
                try:
                    waiting.append(self._queue.get_nowait())
                except queue.Empty:
                    break
            if waiting[-1] is None:
                finished = True
                waiting.pop()
            if not waiting:
                continue
            start = waiting[0][1]
            columns = waiting[0][0] if len(waiting) == 1 else {
                name: np.concatenate([block[name] for block, _ in waiting]) for name in waiting[0][0]}
            try:
                self.on_telemetry(columns, start)
            except Exception:  # telemetry is for watching: a failed frame must not stop the loop
                log.exception("telemetry frame at %d not published", start)

    def _telemetry(self, columns: Columns, start: int) -> None:
        if self._queue is None:
            self.on_telemetry(columns, start)
        else:
            self._queue.put((columns, start))

    def emit(self, k_after: Callable[[int], int]) -> None:
        """Send what is complete; ``k_after(rows)`` is the reference index once ``rows`` rows are recorded.

        Reply chunks first, and telemetry only of rows already sent in them: a watcher never
        sees a row that a stage killed at that moment would take with it (as in playback).
        """
        recorder = self.recorder
        while recorder.length - self.sent >= self.chunk_samples:
            stop = self.sent + self.chunk_samples
            self.on_chunk(recorder.columns(self.sent, stop), self.sent)
            self.sent = stop
            self.on_progress(k_after(stop))
        whole = (self.sent - self.published) // self.telemetry_block
        if whole:  # every whole block at once: a compiled block of 2,000 rows is one piece, not 66
            stop = self.published + whole * self.telemetry_block
            self._telemetry(recorder.columns(self.published, stop), self.published)
            self.published = stop

    def finish(self, k: int) -> None:
        recorder = self.recorder
        if recorder.length > self.sent:
            self.on_chunk(recorder.columns(self.sent), self.sent)
            self.sent = recorder.length
        if recorder.length > self.published:
            self._telemetry(recorder.columns(self.published), self.published)
        if self._queue is not None:
            self._queue.put(None)
            self._publisher.join()
        self.on_progress(k)


def controller_fault(axis: str, error: Exception) -> str:
    """The fault of a loop whose controller failed (the loop ends; the stage goes safe)."""
    return f"controller {axis}: {error}: axis goes to its safe state"


class Executor:
    """Runs operations on one driver, one at a time, with the stage's safety rules."""

    def __init__(
        self,
        driver: StageDriver,
        *,
        watchdog_ms: float = 50.0,
        on_telemetry: BlockSink | None = None,
        on_progress: Callable[[str, int, int], None] | None = None,
        on_event: Callable[[str, str], None] | None = None,
        compiled_loops: bool = True,
    ) -> None:
        self.driver = driver
        self.compiled_loops = compiled_loops  # False: always step co-located controllers from Python
        prepare_executor(driver, compiled_loops)
        self.info = driver.info
        self.axes = driver.info.axes
        self.guard = CommandGuard(self.axes, driver.info.input_range)
        self.watchdog_s = watchdog_ms / 1000.0
        self.last_applied = np.zeros(len(self.axes))
        self.state = "idle"
        self.operation: str | None = None
        self.fault: str | None = None
        self._abort = threading.Event()
        self._lock = threading.RLock()
        self._loop: RemoteLoop | None = None
        self._compiled_running: CompiledLoop | None = None  # the co-located loop in its kernel, for abort()
        self._abort_announced = False  # stop_now() said `aborted`: abort() does not say it again
        self._recording: Recorder | None = None  # the running loop's record (its length when an abort came)
        self._stop_requested_at: int | None = None
        self.last_record: Recorder | None = None  # the last loop's record, whatever its end (until the next loop)
        self._on_telemetry = on_telemetry or (lambda columns, start: None)
        self._on_progress = on_progress or (lambda operation, done, total: None)
        self._on_event = on_event or (lambda event, detail: None)

    # -- bookkeeping -------------------------------------------------------------
    def _begin(self, operation: str, reset: bool, cancelled: Callable[[], bool] = lambda: False) -> None:
        """Start ``operation``; with ``cancelled()`` true (an abort of its lease came before it began)
        it begins aborted: it records nothing and goes to the safe state at once."""
        with self._lock:
            if self.state in ("running", "aborting"):
                raise Busy(f"stage is running {self.operation}")
            self.state, self.operation, self.fault = "running", operation, None
            self._abort.clear()
            self._abort_announced = False
            self._stop_requested_at = None
            if cancelled():  # checked after the clear: an abort() from here on sets the event again
                self._abort.set()
                self._stop_requested_at = 0
            if reset:
                self.driver.reset()
                self.last_applied[:] = 0.0
        self._on_event("operation_started", operation)

    def _end(self, fault: str | None = None) -> None:
        with self._lock:
            self.state = "fault" if fault else "idle"
            self.fault = fault
            finished, self.operation = self.operation, None
        if fault:
            # Every entry into the fault state is announced (the `fault` event of the protocol).
            self._on_event("fault", fault)
        self._on_event("operation_finished", f"{finished}: {fault or 'ok'}")

    def abort(self, reason: str = "abort requested") -> bool:
        """Stop the running operation now and send the stage to its safe state. True if something was running.

        A remote loop stops at once; a co-located loop within :data:`STOP_CHECK_SAMPLES`
        samples (1 ms of stage time), also in the middle of a compiled block; a playback
        at the end of its chunk. The state is ``aborting`` until the safe ramp is done.
        """
        with self._lock:
            announced, self._abort_announced = self._abort_announced, False  # by stop_now()
            running = self.state == "running"
            self._abort.set()
            loop = self._loop
            compiled = self._compiled_running
            if running:
                self.state = "aborting"
                if self._stop_requested_at is None:
                    if compiled is not None:
                        self._stop_requested_at = compiled.request_stop()
                    elif self._recording is not None:
                        self._stop_requested_at = self._recording.length
                    elif loop is not None and not loop.closed:
                        self._stop_requested_at = loop.compiled.rows if loop.compiled is not None else loop.recorder.length
        if loop is not None and not loop.closed:
            self._finish_remote(loop, fault=None, aborted=True)
        if running and not announced:
            self._on_event("aborted", reason)
        return running or announced

    def stop_now(self, reason: str) -> bool:
        """Stop a running compiled loop's kernel at its next check, without waiting for the lock.

        The first step of :meth:`abort`, for a caller that must not wait: the owner's
        liveliness callback, on Zenoh's thread, when the loop's controller died. The
        executor's lock can be held for tens of milliseconds on a loaded machine (its holder
        waits for the GIL), and the stage must be safe within 100 ms of that death.
        :meth:`abort` follows and does the rest; it does not announce the abort again.
        Safe from any thread: it reads one attribute and writes the kernel's stop flag, which
        the kernel reads itself. The ``aborted`` event goes out before the flag is set, so it
        precedes the loop's ``safe_state``. False when no compiled loop runs.
        """
        compiled = self._compiled_running
        if compiled is None:
            return False
        self._abort_announced = True
        self._on_event("aborted", reason)
        requested_at = compiled.request_stop()
        if self._stop_requested_at is None:
            self._stop_requested_at = requested_at
        return True

    def halt(self, reason: str = "halt requested") -> bool:
        """STOP: abort what runs; an idle stage that holds a command ramps to its safe state too. True if it ran."""
        if self.abort(reason):
            return True
        with self._lock:
            if self.state != "idle" or not self.last_applied.any():
                return False
            self.state, self.operation = "aborting", "halt"
        try:
            self._safe_state(reason)
        finally:
            with self._lock:
                self.state, self.operation = "idle", None
        return False

    def last_record_columns(self) -> Columns:
        """What the last loop recorded (a remote loop's rows as of its last step): kept for a holder that died."""
        with self._lock:
            recorder, loop = self.last_record, self._loop
            if recorder is None:
                return {}
            length = recorder.length
            if loop is not None and loop.recorder is recorder and loop.compiled is not None and not loop.closed:
                length = loop.compiled.rows
            return {name: values.copy() for name, values in recorder.columns(0, length).items()}

    @property
    def stop_requested_at(self) -> int | None:
        return self._stop_requested_at

    def clear_fault(self) -> None:
        with self._lock:
            if self.state == "fault":
                self.state, self.fault = "idle", None

    def _safe_state(self, reason: str) -> int:
        """Ramp every axis from its last applied command to 0 V at 1 V/ms (PLANT.md); return samples."""
        ramp = self.guard.ramp_to_safe_state(self.last_applied, self.info.sample_rate)
        if len(ramp):
            self.driver.apply(ramp)
            self.last_applied = ramp[-1].copy()
        self._on_event("safe_state", reason)
        return len(ramp)

    def _record_columns(self, requested: np.ndarray, record: Columns, include_internal: bool) -> Columns:
        columns: Columns = {}
        for i, axis in enumerate(self.axes):
            columns[f"{axis}.command"] = requested[:, i]
            columns[f"{axis}.applied"] = record[f"{axis}.applied"]
            columns[f"{axis}.measured"] = record[f"{axis}.measured"]
            if include_internal:
                for name in ("position", *self.info.internal_signals):
                    key = f"{axis}.{name}"
                    if key in record:
                        columns[key] = record[key]
        return columns

    # -- open-loop playback ------------------------------------------------------
    def playback(
        self,
        commands: np.ndarray,
        *,
        chunk_samples: int = 65536,
        include_internal: bool = True,
        reset: bool = False,
        on_chunk: BlockSink,
        cancelled: Callable[[], bool] = lambda: False,
    ) -> Outcome:
        """Play an (n, n_axes) waveform; hand each recorded chunk to ``on_chunk``."""
        commands = np.asarray(commands, dtype=np.float64)
        self._begin("playback", reset, cancelled)
        saturated = {axis: 0 for axis in self.axes}
        done = 0
        try:
            # Whole waveform checked before anything moves; counted per chunk as it is played,
            # so an aborted playback does not count samples it never played.
            clamped, _ = self.guard.check(commands, count=False)
        except CommandFault as fault:
            outcome = Outcome(0, saturated, fault=str(fault), safe_ramp_samples=self._safe_state(str(fault)))
            self._end(str(fault))
            return outcome
        total = len(commands)
        aborted = False
        for start in range(0, total, chunk_samples):
            if self._abort.is_set():
                aborted = True
                break
            stop = min(start + chunk_samples, total)
            block = clamped[start:stop]
            counts = {axis: int((block[:, i] != commands[start:stop, i]).sum()) for i, axis in enumerate(self.axes)}
            for axis, n in counts.items():
                saturated[axis] += n
            self.guard.count(counts)
            record = self.driver.apply(block)
            self.last_applied = block[-1].copy()
            columns = self._record_columns(commands[start:stop], record, include_internal)
            on_chunk(columns, start)
            self._on_telemetry(columns, start)
            done = stop
            self._on_progress("playback", done, total)
        ramp = self._safe_state("playback aborted") if aborted else 0
        self._end(None)
        return Outcome(done, saturated, aborted=aborted, safe_ramp_samples=ramp,
                       stop_requested_at=self._stop_requested_at if aborted else None)

    # -- co-located closed loop ----------------------------------------------------
    def run_colocated(
        self,
        controllers: dict[str, Controller],
        reference: np.ndarray,
        *,
        telemetry_block: int = 30,
        chunk_samples: int = 65536,
        include_internal: bool = True,
        reset: bool = False,
        preposition: PrePositioner | None = None,
        on_chunk: BlockSink,
        cancelled: Callable[[], bool] = lambda: False,
    ) -> Outcome:
        """Run controller(s) and driver in this process, sample by sample.

        ``reference`` is (n, n_loop_axes) in the order of ``controllers``; axes without a
        controller hold their last applied command. With ``preposition`` the loop first
        tracks its targets until settled (PLANT.md), then the reference from k = 0; the
        record holds both parts and :attr:`Outcome.preposition_samples` says where the run
        proper starts.

        On a simulated stage, with controllers that have a compiled form
        (:mod:`piezolab.control.compiled`), the loop runs compiled, block by block
        (the record handed out between blocks of :data:`COMPILED_BLOCK_SAMPLES`, an abort
        seen within :data:`STOP_CHECK_SAMPLES`); otherwise it steps the controllers from
        Python through :meth:`_apply_row` (an abort seen at the next sample). Both give the
        same record bit for bit. An aborted loop keeps every row it recorded.
        """
        loop_axes = [self.axes.index(axis) for axis in controllers]
        reference = np.asarray(reference, dtype=np.float64)
        self._begin("loop/run", reset, cancelled)
        recorder = Recorder(self._loop_column_names(loop_axes, include_internal, True), capacity=len(reference))
        self._recording = self.last_record = recorder
        saturated = {self.axes[i]: 0 for i in loop_axes}  # as the remote loop reports: its axes only
        total = len(reference)
        stream = _RecordStream(recorder, telemetry_block, chunk_samples, on_chunk, self._on_telemetry,
                               lambda done: self._on_progress("loop/run", done, total))
        if preposition is not None:
            for controller in controllers.values():
                begin_hold(controller)
        compiled = self._compiled_loop(controllers, loop_axes, reference, recorder.names, preposition)
        try:
            if compiled is not None:
                with self._lock:
                    self._compiled_running = compiled
                    if self._abort.is_set():  # an abort came between _begin and here
                        compiled.request_stop()
                stream.publish_in_background()
                fault, aborted, k = self._run_compiled(compiled, list(controllers), recorder, saturated, stream,
                                                       preposition)
            else:
                fault, aborted, k = self._run_stepped(controllers, loop_axes, reference, include_internal, preposition,
                                                      recorder, saturated, stream)
            # Safe first: before the bookkeeping below, which waits for the lock (its holder may
            # wait for the GIL: 38 ms once, after a controller's SIGKILL), and before the rest of
            # the record is sent.
            ramp = self._safe_state(fault or "loop aborted") if (fault or aborted) else 0
        finally:
            with self._lock:
                self._compiled_running = None
                self._recording = None
        stream.finish(k)
        self._end(fault)
        return Outcome(recorder.length, saturated, fault=fault, aborted=aborted, safe_ramp_samples=ramp,
                       preposition_samples=preposition.samples if preposition else 0,
                       preposition_state=preposition.state if preposition else "none",
                       stop_requested_at=self._stop_requested_at if aborted else None)

    def _run_stepped(self, controllers, loop_axes, reference, include_internal, preposition, recorder, saturated,
                     stream) -> tuple[str | None, bool, int]:
        """The co-located loop in Python, one sample at a time (:class:`LoopRows`): (fault, aborted, k)."""
        names = list(controllers)
        rows = LoopRows(list(controllers.values()), reference, preposition)
        command = self.last_applied.copy()
        while not rows.done:
            if self._abort.is_set():
                return None, True, rows.k
            y = self.driver.measure()
            try:
                r, u = rows.commands(y[loop_axes])
            except ArithmeticError as error:  # the Controller protocol's faults: NaN in, NaN from an inverse model
                return controller_fault(names[rows.axis], error), False, rows.k
            command[loop_axes] = u
            try:
                self._apply_row(command, r, loop_axes, recorder, saturated, include_internal)
            except CommandFault as error:
                return str(error), False, rows.k
            rows.advance()
            k = rows.k
            stream.emit(lambda done: k)
        return None, False, rows.k

    def _compiled_loop(self, controllers, loop_axes, reference, names, preposition) -> CompiledLoop | None:
        """The compiled form of this loop, or None (real driver, or a controller without one)."""
        plant = getattr(self.driver, "compiled_plant", None) if self.compiled_loops else None
        if plant is None or plant_kind(plant) is None:
            return None
        forms = [compiled_form(controller) for controller in controllers.values()]
        if any(form is None for form in forms):
            return None
        return CompiledLoop(plant, loop_axes, forms, reference, input_range=(self.guard.low, self.guard.high),
                            command=self.last_applied, record_names=names, preposition=preposition)

    def _run_compiled(self, loop: CompiledLoop, names, recorder, saturated, stream, preposition) -> tuple[str | None, bool, int]:
        """The co-located loop compiled, :data:`COMPILED_BLOCK_SAMPLES` at a time: (fault, aborted, k).

        The kernel itself stops when :meth:`abort` sets its stop flag (every
        :data:`STOP_CHECK_SAMPLES` rows), so a stop does not wait for the block's end.
        """
        fault = None
        counted = loop.guard_counts.copy()

        def k_after(rows: int) -> int:  # the pre-positioning rows come first
            return rows - min(rows, preposition.samples) if preposition is not None else rows

        while not loop.done:
            if self._abort.is_set() and not loop.stop_requested:
                loop.request_stop()  # an abort the flag missed: the kernel stops at its first check
            recorder.reserve(COMPILED_BLOCK_SAMPLES)
            rows, status, axis, value = loop.run(recorder.buffer, recorder.length, COMPILED_BLOCK_SAMPLES)
            recorder.length += rows
            if rows:
                self.last_applied = loop.last_applied.copy()
            counts = loop.guard_counts - counted
            counted = loop.guard_counts.copy()
            self.guard.count({a: int(n) for a, n in zip(self.axes, counts)})
            for axis_name in saturated:
                saturated[axis_name] += int(counts[self.axes.index(axis_name)])
            if status == LOOP_STOPPED:
                return None, True, loop.k
            if status == COMMAND_FAULT:
                fault = str(CommandFault(self.axes[axis], 0, value))
            elif status == CONTROLLER_FAULT:
                fault = controller_fault(names[axis], FloatingPointError(loop.fault_message(axis)))
            stream.emit(k_after)
            if fault:
                break
        return fault, False, loop.k

    def _loop_column_names(self, loop_axes: list[int], include_internal: bool, with_reference: bool) -> list[str]:
        """Column order of :meth:`_apply_row`'s records."""
        names = []
        for axis_index in loop_axes:
            axis = self.axes[axis_index]
            names += [f"{axis}.reference"] if with_reference else []
            names += [f"{axis}.command", f"{axis}.applied", f"{axis}.measured"]
            if include_internal:
                names += [f"{axis}.{name}" for name in ("position", *self.info.internal_signals)]
        return names

    def _apply_row(self, command, reference_row, loop_axes, recorder, saturated, include_internal) -> None:
        """Check, clamp and apply one row; append its record (reference, command, applied, measured…)."""
        requested = command.copy()
        clamped, counts = self.guard.check(requested[None, :])
        record = self.driver.apply(clamped)
        self.last_applied = clamped[0].copy()
        for axis in saturated:
            saturated[axis] += counts[axis]
        row: list[float] = []
        for column, axis_index in enumerate(loop_axes):
            axis = self.axes[axis_index]
            if reference_row is not None:
                row.append(float(reference_row[column]))
            row += [requested[axis_index], record[f"{axis}.applied"][0], record[f"{axis}.measured"][0]]
            if include_internal:
                row += [float(record[f"{axis}.{name}"][0]) for name in ("position", *self.info.internal_signals)]
        recorder.append(row)

    # -- remote lockstep loop ------------------------------------------------------
    def open_remote(self, axes: list[str], *, watchdog_ms: float | None, reset: bool) -> tuple[RemoteLoop, np.ndarray]:
        """Start a lockstep loop; return it and y(0)."""
        unknown = [axis for axis in axes if axis not in self.axes]
        if unknown:
            raise ValueError(f"axes: unknown axis {unknown[0]!r}; this stage has {list(self.axes)}")
        self._begin("loop/remote", reset)
        loop_axes = [self.axes.index(axis) for axis in axes]
        names = self._loop_column_names(loop_axes, True, False)
        watchdog_s = (watchdog_ms / 1000.0) if watchdog_ms else self.watchdog_s
        loop = RemoteLoop(secrets.token_hex(8), loop_axes, watchdog_s, Recorder(names), {axis: 0 for axis in axes})
        self.last_record = loop.recorder
        plant = getattr(self.driver, "compiled_plant", None) if self.compiled_loops else None
        if plant_kind(plant) is not None:
            loop.compiled = CompiledRow(plant, loop_axes, input_range=(self.guard.low, self.guard.high),
                                        command=self.last_applied, record_names=names, record=loop.recorder.buffer)
            loop.counted = np.zeros_like(loop.compiled.guard_counts)
        with self._lock:
            self._loop = loop
            self._loop_command = loop.compiled.command if loop.compiled is not None else self.last_applied.copy()
            if loop.compiled is not None:
                # The kernel keeps the applied row up to date in place: no copy per step (detached at the end).
                self.last_applied = loop.compiled.last_applied
        return loop, self.driver.measure()

    def step_remote(self, token: str, commands: dict[str, float]) -> np.ndarray:
        """Apply u(k) (per loop axis, by name); return y(k+1) for every axis."""
        with self._lock:
            loop = self._loop
            if loop is None or loop.token != token:
                raise KeyError("loop: unknown loop (never opened, or closed)")
            if loop.closed:
                if loop.outcome is not None and loop.outcome.aborted:
                    raise Aborted("loop: the loop was aborted; close it to collect its record")
                raise Faulted(loop.fault or "loop closed")
            loop.last_command = time.monotonic()
            values = []
            for axis_index in loop.axes_index:
                axis = self.axes[axis_index]
                if axis not in commands:
                    raise ValueError(f"payload: column {axis}.command is missing from the step frame")
                values.append(commands[axis])
            try:
                if loop.compiled is not None:
                    self._apply_compiled_row(loop, values)
                else:
                    command = self._loop_command
                    command[loop.axes_index] = values
                    self._apply_row(command, None, loop.axes_index, loop.recorder, loop.saturated, True)
            except CommandFault as fault:
                self._finish_remote(loop, fault=str(fault), aborted=False)
                raise Faulted(str(fault)) from None
            return self.driver.measure()

    def frame_stepper(self, token: str, request_prefix: bytes) -> CompiledRow | None:
        """The open loop's compiled row, its hot path enabled for step frames of ``request_prefix``.

        For a loop on a simulated stage: the service then hands each step frame of this
        layout to ``row.frame_step`` (request bytes to reply bytes in one kernel call, no
        lock: :func:`~piezolab.control._compiled.remote_frame_step`) and anything it declines
        to :meth:`step_remote`. None unless ``token`` is the open loop and it has a compiled
        row. At ~30 kHz on a shared machine every Python call on the stage's path costs a
        microsecond or so once the caches have gone cold between steps: the hot path has
        none but the kernel's.
        """
        with self._lock:
            loop = self._loop
            if loop is None or loop.token != token or loop.closed or loop.compiled is None:
                return None
            return loop.compiled if loop.compiled.bind_frames(request_prefix) else None

    def note_clamped(self, token: str) -> None:
        """The hot path clamped a command: count it (as :meth:`step_remote` does)."""
        with self._lock:
            loop = self._loop
            if loop is not None and loop.token == token and loop.compiled is not None:
                self._count_clamped(loop)

    def _apply_compiled_row(self, loop: RemoteLoop, values: list[float]) -> None:
        """:meth:`_apply_row` for a remote loop on a simulated stage, in one kernel call."""
        row, recorder = loop.compiled, loop.recorder
        recorder.length = row.rows  # the hot path records too
        recorder.reserve(1)
        status, axis, value, clamped = row.apply(np.asarray(values, dtype=np.float64), recorder.buffer)
        if status == COMMAND_FAULT:
            raise CommandFault(self.axes[axis], 0, value)
        recorder.length = row.rows
        if clamped:  # rare
            self._count_clamped(loop)

    def _count_clamped(self, loop: RemoteLoop) -> None:
        """Count the samples the compiled step clamped since the last count, per axis."""
        row = loop.compiled
        counts = row.guard_counts - loop.counted
        self.guard.count({a: int(n) for a, n in zip(self.axes, counts)})
        for axis_name in loop.saturated:
            loop.saturated[axis_name] += int(counts[self.axes.index(axis_name)])
        loop.counted = row.guard_counts.copy()

    def check_watchdog(self) -> bool:
        """Called periodically by the service: a loop with no command for too long goes safe.

        A compiled loop's hot path stamps no time (a Python call per step): the check sees
        its step counter move and stamps the time then, so the watchdog fires between
        ``watchdog_s`` and ``watchdog_s`` plus one check period after the last step.
        Returns True when the open loop has stepped since the last check.
        """
        with self._lock:
            loop = self._loop
            if loop is None or loop.closed:
                return False
            now = time.monotonic()
            advanced = False
            if loop.compiled is not None and loop.compiled.steps != loop.steps_seen:
                loop.steps_seen, loop.last_command, advanced = loop.compiled.steps, now, True
            late = now - loop.last_command > loop.watchdog_s
        if late:
            detail = f"watchdog: no command for more than {loop.watchdog_s * 1000:.0f} ms"
            self._on_event("watchdog", detail)
            self._finish_remote(loop, fault=detail, aborted=False)
        return advanced

    def close_remote(self, token: str) -> tuple[Outcome, Columns]:
        with self._lock:
            loop = self._loop
            if loop is None or loop.token != token:
                raise KeyError("loop: unknown loop (never opened, or closed)")
        outcome = self._finish_remote(loop, fault=None, aborted=False)
        with self._lock:
            self._loop = None
        return outcome, loop.recorder.columns()

    def _finish_remote(self, loop: RemoteLoop, *, fault: str | None, aborted: bool) -> Outcome:
        with self._lock:
            if loop.closed:
                return loop.outcome
            loop.closed = True
            loop.fault = fault
            if loop.compiled is not None:
                loop.recorder.length = loop.compiled.detach()  # no step from now on; the plant has its noise back
                self._count_clamped(loop)  # a clamp the hot path has not reported yet
                self.last_applied = loop.compiled.last_applied.copy()  # detached from the kernel's row
            ramp = self._safe_state(fault or "loop aborted") if (fault or aborted) else 0
            loop.outcome = Outcome(loop.recorder.length, dict(loop.saturated), fault=fault, aborted=aborted,
                                   safe_ramp_samples=ramp, stop_requested_at=self._stop_requested_at if aborted else None)
            self._end(fault)
            return loop.outcome
