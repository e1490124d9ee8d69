"""Compiled forms of the controllers, the compiled co-located loop that runs them, and both ends of the remote loop's step.

:func:`compiled_form` hands out a controller's own constant and state arrays — the
controllers keep them in the slots their kernels step, and their Python ``step`` is that
kernel (:mod:`piezolab.control._stepping`) — which a loop packs copies of (a snapshot: the
Python object does not follow the compiled run). Controllers with a compiled form: ``pid``,
``imc`` (sandwich or Hammerstein model; Ĥ and Ĥ⁻¹ of the Bouc–Wen, generalised-PI,
discretised-Preisach and expanded-input NN families) and ``ff_pid``. Others (``compound``)
return None, and the stage executor steps them from Python.

:class:`CompiledLoop` is the co-located loop of the stage executor — plant, rated-range
clamp, pre-positioning, controllers — in one numba loop, run block by block so that the
executor can check for an abort, publish telemetry and stream the record in between.
The remote loop's step is compiled at both ends, one kernel call each: the stage's
:class:`CompiledRow` (request bytes → check, clamp, apply, record → reply bytes) and the
client's :class:`CompiledRemoteClient` (reply bytes → the co-located loop's own row of
controllers → next request bytes). Their kernels take their arrays packed (:func:`_pack`).
The loop and the stage's row step the plant's own kernel on its arrays in place
(:meth:`~piezolab.plants.base.Plant.kernel_arrays`, :meth:`~piezolab.plants.base.Plant.noise_ahead`),
which is why they only run on the reference plants of :mod:`piezolab.plants`.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np

from piezolab.control import _compiled as K
from piezolab.control._stepping import STEP_KERNELS, KernelState, flat, non_finite_input
from piezolab.control.pid import PID
from piezolab.control.tracking import PrePositioner
from piezolab.plants import _kernels as plant_kernels
from piezolab.plants import _zoo_kernels as zoo_kernels
from piezolab.plants.base import Plant

__all__ = ["CLIENT_DONE", "CLIENT_FAULT", "CLIENT_LAYOUT", "LOOP_STOPPED", "STEP_CLAMPED", "STEP_DECLINED", "STEP_OK",
           "STOP_CHECK_SAMPLES",
           "CompiledController", "CompiledLoop", "CompiledRemoteClient", "CompiledRow", "CompiledStepper",
           "compiled_form", "plant_kind", "warm_up", "warm_up_client", "warm_up_steps"]

# CompiledRow.frame_step's status: applied; applied with a command clamped (count it); declined (take the general path)
STEP_OK, STEP_CLAMPED, STEP_DECLINED = K.STEP_OK, K.STEP_CLAMPED, K.STEP_DECLINED
# CompiledRemoteClient.step's status when it sends nothing (otherwise: the rows recorded, >= 1)
CLIENT_DONE, CLIENT_LAYOUT, CLIENT_FAULT = K.CLIENT_DONE, K.CLIENT_LAYOUT, K.CLIENT_FAULT
# CompiledLoop.run's status when a stop was requested (request_stop); it looks every STOP_CHECK_SAMPLES rows
LOOP_STOPPED, STOP_CHECK_SAMPLES = K.STOPPED, K.STOP_CHECK_SAMPLES

_PRE_STATES = {K.PRE_MOVING: "moving", K.PRE_SETTLED: "settled", K.PRE_TIMEOUT: "timeout"}


@dataclass
class CompiledController:
    """One controller as the kernels see it: its kind and ``N_FLOAT_SLOTS`` / ``N_INT_SLOTS`` arrays."""

    kind: int
    floats: list[np.ndarray]
    ints: list[np.ndarray]
    name: str  # the controller's type, for the fault messages
    fault_message: str  # what the controller raises where its arithmetic gives NaN (``K.FAULT_NAN``)

    def fault(self, int_state: np.ndarray) -> str:
        """The message of the fault a kernel reported, from the controller's ``I_ST`` slot (``K.IST_FAULT``)."""
        if int_state[K.IST_FAULT] == K.FAULT_INPUT:
            return non_finite_input(self.name)
        return self.fault_message


def _f(values) -> np.ndarray:
    return np.array(values, dtype=np.float64).reshape(-1)


def _i(values) -> np.ndarray:
    return np.array(values, dtype=np.int64).reshape(-1)


def compiled_form(controller) -> CompiledController | None:
    """The controller's compiled form, or None if it has none (``compound``: stepped from Python).

    The slots are views of the controller's own state arrays (a :class:`~piezolab.control._stepping.KernelState`:
    its ``step`` is the same kernel); a loop or a :class:`CompiledStepper` packs copies of
    them, so the Python object does not follow the compiled run.
    """
    state = getattr(controller, "_kernel", None)
    if not isinstance(state, KernelState):
        return None
    floats, ints = state.slots()
    return CompiledController(state.kind, floats, ints, state.name, state.nan_message)


def plant_kind(plant) -> int | None:
    """Which plant kernel the compiled loop calls for ``plant`` (None: a kernel it does not know).

    The reference plants' kernels, and the plant zoo's one (the cc zoo runs on ``cc_run``).
    """
    if not isinstance(plant, Plant):
        return None
    return {plant_kernels.xt_run: K.XT_PLANT, plant_kernels.cc_run: K.CC_PLANT,
            zoo_kernels.zoo_run: K.ZOO_PLANT}.get(plant.kernel_arrays().kernel)


class _PlantRow:
    """What every compiled row on a reference ``plant`` needs: the plant's kernel, the rated range and the record's sources.

    ``loop_axes``: the plant's axis index of each loop axis; ``command``: the row of
    commands (every axis; the loop overwrites its axes, the others keep theirs);
    ``record_names``: the record's rows, ``<axis>.reference``, ``<axis>.command`` (as
    requested) or any column of the plant's output. ``guard_counts`` (clamped samples per
    plant axis) and ``last_applied`` follow the rows applied.
    """

    def __init__(self, plant: Plant, loop_axes: list[int], *, input_range: tuple[float, float],
                 command: np.ndarray, record_names: list[str]) -> None:
        kind = plant_kind(plant)
        if kind is None:
            raise TypeError(f"{type(self).__name__}: {type(plant).__name__} is not a reference plant")
        self.plant, self.plant_kind = plant, kind
        self.arrays = plant.kernel_arrays()
        self.loop_axes = _i(loop_axes)
        self.low, self.high = float(input_range[0]), float(input_range[1])
        self.command = _f(command)
        self.last_applied = self.command.copy()
        self.guard_counts = np.zeros(len(plant.axes), dtype=np.int64)
        axes = list(plant.axes)
        loop_names = [axes[j] for j in loop_axes]
        sources, source_axes = [], []
        for name in record_names:
            axis, signal = name.split(".", 1)
            if signal == "reference":
                sources.append(K.SOURCE_REFERENCE)
            elif signal == "command":
                sources.append(K.SOURCE_COMMAND)
            else:
                sources.append(plant.columns.index(name))
            source_axes.append(loop_names.index(axis) if axis in loop_names else 0)
        self.sources, self.source_axes = _i(sources), _i(source_axes)
        self.r_used = np.zeros(len(loop_axes))
        self.u1 = np.zeros((1, len(axes)))
        self.out1 = np.zeros((len(plant.columns), 1))


# The longest step-frame prefix (header and columns) the stage's hot path takes: a loop's is ~100 bytes.
MAX_FRAME_PREFIX = 1024


class CompiledRow(_PlantRow):
    """A remote loop's rows on a reference ``plant``: check, clamp, apply, record (:func:`~piezolab.control._compiled.apply_row`).

    From :meth:`__init__` to :meth:`detach` the row owns the loop's counters, in
    :attr:`control` (``K.CTL_*``): whether the loop is open, the next record column, the
    plant's noise position (the plant's own ``_noise_pos`` is stale meanwhile) and the
    steps applied (the stage's watchdog reads it). Two ways in, both under the GIL: the
    executor's :meth:`apply` under its lock, and the service's hot path
    :attr:`frame_step` (a step frame's bytes to the reply's, no lock: see
    :func:`~piezolab.control._compiled.remote_frame_step`), which exists once
    :meth:`bind_frames` has been given the frames' layout.
    """

    def __init__(self, plant: Plant, loop_axes: list[int], *, input_range: tuple[float, float],
                 command: np.ndarray, record_names: list[str], record: np.ndarray, column: int = 0) -> None:
        super().__init__(plant, loop_axes, input_range=input_range, command=command, record_names=record_names)
        control = np.zeros(K.N_CONTROL, dtype=np.int64)
        control[K.CTL_OPEN], control[K.CTL_COLUMN], control[K.CTL_NOISE_POS] = 1, column, plant.noise_position
        self._record = record
        self._pack_row(control)
        self.frame_step = None  # frame_step(request bytes, reply bytearray) -> STEP_*: see bind_frames

    def _pack_row(self, control: np.ndarray) -> None:
        """The row's arrays packed for :func:`~piezolab.control._compiled.remote_frame_step`; the attributes become views."""
        ints = [None] * K.N_REMOTE_INT_PIECES
        ints[K.RI_LOOP_AXES], ints[K.RI_GUARD_COUNTS], ints[K.RI_CONTROL] = self.loop_axes, self.guard_counts, control
        ints[K.RI_SOURCES], ints[K.RI_SOURCE_AXES] = self.sources, self.source_axes
        ints[K.RI_PREFIX] = np.zeros(MAX_FRAME_PREFIX, dtype=np.int64)  # bind_frames writes it (in place)
        ints[K.RI_CONSTANTS] = [self.plant_kind, self.arrays.meas_index, 0]
        floats = [None] * K.N_REMOTE_FLOAT_PIECES
        floats[K.RF_COMMAND], floats[K.RF_LAST_APPLIED], floats[K.RF_R_USED] = self.command, self.last_applied, self.r_used
        floats[K.RF_U1], floats[K.RF_OUT1], floats[K.RF_CONSTANTS] = self.u1, self.out1, [self.low, self.high]
        self._ints, self._floats, iv, fv = _pack(ints, floats)
        self.loop_axes, self.guard_counts, self.control = iv[K.RI_LOOP_AXES], iv[K.RI_GUARD_COUNTS], iv[K.RI_CONTROL]
        self.sources, self.source_axes = iv[K.RI_SOURCES], iv[K.RI_SOURCE_AXES]
        self.command, self.last_applied, self.r_used = fv[K.RF_COMMAND], fv[K.RF_LAST_APPLIED], fv[K.RF_R_USED]
        self.u1, self.out1 = fv[K.RF_U1].reshape(self.u1.shape), fv[K.RF_OUT1].reshape(self.out1.shape)
        self._prefix, self._constants = iv[K.RI_PREFIX], iv[K.RI_CONSTANTS]

    @property
    def rows(self) -> int:
        """Rows recorded so far (the next record column)."""
        return int(self.control[K.CTL_COLUMN])

    @property
    def steps(self) -> int:
        """Rows applied since the loop opened, by either way in (the watchdog's clock)."""
        return int(self.control[K.CTL_STEPS])

    def bind_frames(self, request_prefix: bytes) -> bool:
        """Enable :attr:`frame_step` for requests of ``request_prefix``'s bytes and one float64 word per loop axis.

        False (nothing enabled) for a prefix longer than :data:`MAX_FRAME_PREFIX` bytes."""
        if len(request_prefix) > len(self._prefix):
            return False
        self._prefix[: len(request_prefix)] = np.frombuffer(request_prefix, dtype=np.uint8)
        self._constants[2] = len(request_prefix)
        self._rebind()
        return True

    def _rebind(self) -> None:
        # A new generation first: a frame_step bound to the buffers being replaced declines from now on.
        self.control[K.CTL_GENERATION] += 1
        a, (noise, _) = self.arrays, self.plant.noise_ahead(0)
        self.frame_step = functools.partial(
            K.remote_frame_step, a.params, a.state, noise, a.sat_call, a.sat_total,
            self._ints, self._floats, self._record, int(self.control[K.CTL_GENERATION]))

    def make_room(self, record: np.ndarray) -> None:
        """Before a row: the record's buffer (``record``, maybe grown) and a noise column; rebinds what changed."""
        plant = self.plant
        changed = record is not self._record
        noise, _ = plant.noise_ahead(0)  # the buffer as it is (the row holds the position)
        if self.control[K.CTL_NOISE_POS] >= noise.shape[1]:
            self.control[K.CTL_GENERATION] += 1  # before the old buffer goes: see _rebind
            plant.noise_position = int(self.control[K.CTL_NOISE_POS])
            _, self.control[K.CTL_NOISE_POS] = plant.noise_ahead(1)
            changed = True
        if changed:
            self._record = record
            if self.frame_step is not None:
                self._rebind()  # a new generation: the old binding declines

    def apply(self, values: np.ndarray, record: np.ndarray) -> tuple[int, int, float, int]:
        """Apply u(k) of the loop axes (``values``, loop order), recorded in ``record``'s next column.

        Returns (status, axis, value, clamped): ``K.OK`` or ``K.COMMAND_FAULT`` with the
        stage axis and its non-finite value (nothing applied), and the samples clamped.
        """
        self.make_room(record)
        a, (noise, _) = self.arrays, self.plant.noise_ahead(0)
        status, axis, value, clamped = K.apply_row(
            self.plant_kind, a.params, a.state, noise, a.sat_call, a.sat_total, self.low,
            self.high, self.loop_axes, self.command, self.last_applied, self.guard_counts, record, self.sources,
            self.source_axes, self.r_used, self.u1, self.out1, self.control, _f(values))
        return int(status), int(axis), float(value), int(clamped)

    def detach(self) -> int:
        """Close the loop to both ways in, hand the noise position back to the plant; return the rows recorded."""
        self.control[K.CTL_OPEN] = 0  # frame_step declines from now on (kept: the service may still hold it)
        self.plant.noise_position = int(self.control[K.CTL_NOISE_POS])
        return self.rows


def _pack(int_pieces: list[np.ndarray], float_pieces: list[np.ndarray]) -> tuple[np.ndarray, np.ndarray, list, list]:
    """Arrays packed into one int64 and one float64 buffer for a kernel (``_compiled._piece``): (ints, floats, views).

    ``ints`` starts with the offsets of its pieces, then of ``floats``' pieces; the views
    are the pieces in the new buffers (their values copied), for the caller to keep
    instead of the arrays it packed.
    """
    head = len(int_pieces) + 1 + len(float_pieces) + 1
    int_offsets = head + np.concatenate([[0], np.cumsum([np.size(p) for p in int_pieces])])
    float_offsets = np.concatenate([[0], np.cumsum([np.size(p) for p in float_pieces])])
    ints = np.concatenate([int_offsets, float_offsets, *[np.asarray(p, dtype=np.int64).ravel() for p in int_pieces]])
    floats = np.concatenate([np.zeros(0), *[np.asarray(p, dtype=np.float64).ravel() for p in float_pieces]])
    ints, floats = ints.astype(np.int64), floats.astype(np.float64)
    int_views = [ints[int_offsets[j]:int_offsets[j + 1]] for j in range(len(int_pieces))]
    float_views = [floats[float_offsets[j]:float_offsets[j + 1]] for j in range(len(float_pieces))]
    return ints, floats, int_views, float_views


class CompiledRemoteClient:
    """The controller side of a remote loop, compiled: from a reply's bytes to the next request's in one call.

    The loop axes' ``controllers`` (compiled forms, loop order) follow ``reference``
    ((n, n_loop) µm), after pre-positioning with ``preposition`` — the rows of
    :func:`~piezolab.control._compiled._row_commands`, as the co-located loop runs them,
    so both placements give the same commands bit for bit. :attr:`request` is the next
    request's bytes (``request_prefix`` then u(k) per loop axis); :attr:`record` gets
    r(k), u(k), y(k) per row (rows c, n + c, 2n + c). Call :meth:`learn_reply` with the
    layout of the stage's replies; until then (and for any other layout) :attr:`step`
    asks for the reply to be decoded (``K.CLIENT_LAYOUT``). :attr:`ys` is y(k) of the
    loop axes, to be set where a reply was decoded.
    """

    def __init__(self, controllers: list[CompiledController], reference: np.ndarray, y0, request_prefix: bytes, *,
                 preposition: PrePositioner | None = None) -> None:
        self.plan = _LoopPlan(controllers, reference, preposition)
        n_loop = len(controllers)
        extra = preposition.max_samples + 1 if preposition is not None else 0
        self.record = np.zeros((3 * n_loop, len(self.plan.reference) + extra))
        if len(request_prefix) % 8:
            raise ValueError("request_prefix: a frame's data starts on a multiple of 8 bytes")
        self.request = bytearray(request_prefix + bytes(8 * n_loop))
        self._pack(y0, np.arange(n_loop) + len(request_prefix) // 8, b"", -1, np.zeros(n_loop))

    def _pack(self, ys, request_positions, reply_prefix: bytes, reply_length: int, reply_positions) -> None:
        p = self.plan
        (f_buffer, f_offsets), (i_buffer, i_offsets) = p.floats, p.ints
        int_pieces = [None] * K.N_CLIENT_INT_PIECES
        int_pieces[K.CI_KINDS], int_pieces[K.CI_F_OFFSETS], int_pieces[K.CI_I_OFFSETS] = p.kinds, f_offsets, i_offsets
        int_pieces[K.CI_I_BUFFER], int_pieces[K.CI_PROGRESS], int_pieces[K.CI_IN_BAND] = i_buffer, p.progress, p.in_band
        int_pieces[K.CI_REPLY_POSITIONS], int_pieces[K.CI_REQUEST_POSITIONS] = reply_positions, request_positions
        int_pieces[K.CI_REPLY_PREFIX] = np.frombuffer(reply_prefix, dtype=np.uint8)
        int_pieces[K.CI_CONSTANTS] = [p.hold_samples, p.max_samples, reply_length]
        float_pieces = [None] * K.N_CLIENT_FLOAT_PIECES
        float_pieces[K.CF_F_BUFFER], float_pieces[K.CF_TARGETS], float_pieces[K.CF_R_USED] = f_buffer, p.targets, p.r_used
        float_pieces[K.CF_YS], float_pieces[K.CF_CONSTANTS] = ys, [p.band]
        self._ints, self._floats, iv, fv = _pack(int_pieces, float_pieces)
        # From here the plan's state lives in the packed buffers.
        p.kinds, p.progress, p.in_band = iv[K.CI_KINDS], iv[K.CI_PROGRESS], iv[K.CI_IN_BAND]
        p.ints = (iv[K.CI_I_BUFFER], iv[K.CI_I_OFFSETS])
        p.floats = (fv[K.CF_F_BUFFER], iv[K.CI_F_OFFSETS])
        p.targets, p.r_used, self.ys = fv[K.CF_TARGETS], fv[K.CF_R_USED], fv[K.CF_YS]
        self._request_positions = iv[K.CI_REQUEST_POSITIONS]
        self.step = functools.partial(K.client_step, self._ints, self._floats, p.reference, self.record, self.request)

    def learn_reply(self, prefix: bytes, length: int, positions: list[int]) -> None:
        """Replies ``length`` bytes long, ``prefix``'s first, y of loop axis c in float64 word ``positions[c]``."""
        self._pack(self.ys, self._request_positions, prefix, length, positions)

    @property
    def rows(self) -> int:
        return int(self.plan.progress[K.LOOP_ROWS])

    def fault_message(self) -> str:
        """The message of the controller fault the last :attr:`step` reported (``CLIENT_FAULT``)."""
        return self.plan.fault_message(int(self.plan.progress[K.LOOP_FAULT_AXIS]))

    def sync_preposition(self) -> None:
        self.plan.sync_preposition()


class _LoopPlan:
    """What a loop's controllers run: their compiled forms, the reference and the pre-positioning, with its progress.

    ``controllers`` in the order of the loop axes and of the columns of ``reference``
    ((n, n_loop) µm). With ``preposition`` the loop first settles on its targets
    (:class:`PrePositioner` semantics; :meth:`sync_preposition` updates its counters).
    """

    def __init__(self, controllers: list[CompiledController], reference: np.ndarray,
                 preposition: PrePositioner | None) -> None:
        n_loop = len(controllers)
        self.controllers = controllers
        # A writable copy: a read-only array is another numba type, which would compile the kernel anew.
        self.reference = np.array(reference, dtype=np.float64, order="C").reshape(-1, n_loop)
        self.kinds = _i([c.kind for c in controllers])
        self.floats = flat([a for c in controllers for a in c.floats], np.float64)
        self.ints = flat([a for c in controllers for a in c.ints], np.int64)
        self.preposition = preposition
        self.progress = np.zeros(K.N_PROGRESS, dtype=np.int64)
        if preposition is not None:
            self.targets = _f(preposition.targets)
            self.in_band = preposition._in_band.astype(np.int64).copy()
            pre = (preposition.band_um, preposition.hold_samples, preposition.max_samples)
            state = {v: k for k, v in _PRE_STATES.items()}[preposition.state]
            self.progress[[K.LOOP_HOLDING, K.LOOP_PRE_SAMPLES, K.LOOP_PRE_STATE]] = (
                0 if preposition.done else 1, preposition.samples, state)
        else:
            self.targets, self.in_band = np.zeros(n_loop), np.zeros(n_loop, dtype=np.int64)
            pre = (1.0, 1, 0)
            self.progress[K.LOOP_PRE_STATE] = K.PRE_SETTLED
        self.band, self.hold_samples, self.max_samples = float(pre[0]), int(pre[1]), int(pre[2])
        self.r_used = np.zeros(n_loop)

    @property
    def k(self) -> int:
        """Index into the reference of the next sample (the run proper)."""
        return int(self.progress[K.LOOP_K])

    def fault_message(self, axis: int) -> str:
        """The message of loop axis ``axis``'s controller fault (a kernel's ``CONTROLLER_FAULT``)."""
        buffer, offsets = self.ints
        slot = axis * K.N_INT_SLOTS + K.I_ST
        return self.controllers[axis].fault(buffer[offsets[slot]:offsets[slot + 1]])

    def sync_preposition(self) -> None:
        pre = self.preposition
        if pre is not None:
            pre.samples = int(self.progress[K.LOOP_PRE_SAMPLES])
            pre.state = _PRE_STATES[int(self.progress[K.LOOP_PRE_STATE])]
            pre._in_band[:] = self.in_band


class CompiledLoop(_PlantRow):
    """The co-located loop on a reference ``plant``, compiled; see :func:`~piezolab.control._compiled.closed_loop`.

    As :class:`_PlantRow`, with the ``controllers``, ``reference`` and ``preposition`` of
    :class:`_LoopPlan`.
    """

    def __init__(self, plant: Plant, loop_axes: list[int], controllers: list[CompiledController],
                 reference: np.ndarray, *, input_range: tuple[float, float], command: np.ndarray,
                 record_names: list[str], preposition: PrePositioner | None = None) -> None:
        super().__init__(plant, loop_axes, input_range=input_range, command=command, record_names=record_names)
        self.plan = _LoopPlan(controllers, reference, preposition)

    @property
    def k(self) -> int:
        """Index into the reference of the next sample (the run proper)."""
        return self.plan.k

    @property
    def done(self) -> bool:
        return self.k >= len(self.plan.reference)

    def request_stop(self) -> int:
        """Stop the loop at its next stop check, also while :meth:`run` is in a block (from any thread).

        Returns the rows done at the kernel's last check before the request: the loop
        stops within :data:`STOP_CHECK_SAMPLES` rows of it (the kernel runs without the GIL
        and reads the flag itself; the flag is set before the count is read).
        """
        self.plan.progress[K.LOOP_STOP] = 1
        return int(self.plan.progress[K.LOOP_CHECKED])

    @property
    def stop_requested(self) -> bool:
        return bool(self.plan.progress[K.LOOP_STOP])

    def fault_message(self, axis: int) -> str:
        """The message of loop axis ``axis``'s controller fault (:meth:`run`'s ``CONTROLLER_FAULT``)."""
        return self.plan.fault_message(axis)

    def run(self, record: np.ndarray, row0: int, max_rows: int) -> tuple[int, int, int, float]:
        """Up to ``max_rows`` samples into columns ``row0…`` of ``record``: (rows, status, axis, value).

        status ``OK``; ``COMMAND_FAULT``: stage axis ``axis``'s command ``value`` is not
        finite (not applied); ``CONTROLLER_FAULT``: loop axis ``axis``'s controller failed;
        :data:`LOOP_STOPPED`: :meth:`request_stop` was called (at most
        :data:`STOP_CHECK_SAMPLES` rows after it).
        """
        a, p = self.arrays, self.plan
        noise, position = self.plant.noise_ahead(max_rows)
        rows, status, axis, value = K.closed_loop(
            self.plant_kind, a.params, a.state, noise, position, a.sat_call,
            a.sat_total, a.meas_index, self.low, self.high, self.loop_axes, self.command,
            self.last_applied, self.guard_counts, p.kinds, p.floats, p.ints, p.reference, p.progress,
            p.targets, p.band, p.hold_samples, p.max_samples, p.in_band, record, row0, self.sources,
            self.source_axes, self.r_used, self.u1, self.out1, max_rows)
        self.plant.noise_position = position + int(rows)
        p.sync_preposition()
        return int(rows), int(status), int(axis), float(value)


class CompiledStepper:
    """A copy of a controller's compiled form, stepped: ``step(y, r)`` is one kernel call.

    Gives the commands of the controller it was made from bit for bit (the same kernel on a
    copy of its state; tests/unit/test_controller_suite.py), for runners that step a
    controller from Python one sample at a time, such as the remote loop's client, without
    moving the controller itself. Has the optional ``hold()`` / ``start_reference()`` of
    the controller protocol.
    """

    def __init__(self, controller, form: CompiledController) -> None:
        self.controller = controller
        self.reference = getattr(controller, "reference", None)
        self.kind = form.kind
        self.form = form
        self.floats = flat(form.floats, np.float64)
        self.ints = flat(form.ints, np.int64)
        buffer, offsets = self.ints
        self._int_state = buffer[offsets[K.I_ST]:offsets[K.I_ST + 1]]
        self._kernel = STEP_KERNELS[self.kind]  # the kind's own kernel (one law compiled, not all three)
        self._kernel_args = (*self.floats, *self.ints)  # built once: the arrays are updated in place

    @classmethod
    def of(cls, controller) -> "CompiledStepper | None":
        form = compiled_form(controller)
        return None if form is None else cls(controller, form)

    def step(self, y: float, r: float) -> float:
        u, ok = self._kernel(*self._kernel_args, y, r)
        if not ok:
            raise FloatingPointError(self.form.fault(self._int_state))
        return u

    def hold(self) -> None:
        self._int_state[K.IST_TRACKING] = 0

    def start_reference(self) -> None:
        if self.reference is None:
            raise ValueError("start_reference: the controller has no reference")
        self._int_state[K.IST_TRACKING], self._int_state[K.IST_K] = 1, 0

    def to_json(self):
        return self.controller.to_json()


def warm_up(plant_type: type[Plant] | None = None) -> None:
    """Compile (or load from numba's cache) the stage's kernels: the loop and the remote loop's steps.

    Runs a few samples of a PID loop on a throwaway plant of ``plant_type`` (default: the
    xt-stage; every reference plant's kernel arrays have the same numba types, so one plant
    compiles the kernels for all of them), so that the first real loop does not wait for the
    compiler. The remote client's kernel: :func:`warm_up_client`; the controllers' Python
    steps: :func:`warm_up_steps`; all of them, timed: :mod:`piezolab.control.warm`.
    """
    if plant_type is None:
        from piezolab.plants.xt_stage import XTStage as plant_type  # the default: a reference plant
    plant = plant_type()
    n_axes = len(plant.axes)
    loop_axes = list(range(n_axes))  # the kernels' types do not depend on the number of loop axes
    names = [f"{plant.axes[j]}.{signal}" for j in loop_axes for signal in ("reference", "command", "measured")]
    loop = CompiledLoop(plant, loop_axes, [compiled_form(PID(kp=0.0)) for _ in loop_axes], np.zeros((2, n_axes)),
                        input_range=plant.input_range, command=np.zeros(n_axes), record_names=names)
    loop.run(np.zeros((len(names), 2)), 0, 2)
    record = np.zeros((len(names) - 1, 2))
    row = CompiledRow(plant, loop_axes, input_range=plant.input_range, command=np.zeros(n_axes),
                      record_names=names[1:], record=record)
    row.apply(np.zeros(n_axes), record)
    # the hot path's types: a request as received bytes (read-only), a reply being written
    row.bind_frames(bytes(8))
    row.frame_step(bytes(8 * (n_axes + 1)), bytearray(8 * (n_axes + 1)))
    row.detach()


def warm_up_client() -> None:
    """Compile (or load from numba's cache) :class:`CompiledRemoteClient`'s kernel, as the first remote loop would."""
    client = CompiledRemoteClient([compiled_form(PID(kp=0.0))], np.zeros((2, 1)), [0.0], bytes(8))
    client.learn_reply(bytes(8), 16, [1])
    client.step(b"")
    client.step(bytes(16))


def warm_up_steps() -> None:
    """Compile (or load from numba's cache) the Python step of every controller kind with a kernel (``STEP_KERNELS``).

    One step of a PID, an IMC and a feedforward-PID on a small Bouc–Wen sandwich (the
    kernels' types do not depend on the model: one IMC compiles Ĥ's and Ĥ⁻¹'s kernels of
    every family), through the controllers' own ``step`` and a :class:`CompiledStepper`
    (the same kernels, called alike), as a loop stepped from Python (a mix with the compound
    controller, the stage executor's general path) or a test would.
    """
    from piezolab.control.feedforward import FeedforwardPID  # here: compiled.py is imported by the stage at start
    from piezolab.control.imc import IMCController
    from piezolab.models import LTIModel, SandwichModel
    from piezolab.models.hysteresis_models import BoucWenHysteresis

    h = BoucWenHysteresis(1.0, 0.5, 0.1, 0.1)
    model = SandwichModel(LTIModel((0.0, 0.5), (1.0, -0.5)), h, LTIModel((0.0, 0.5), (1.0, -0.5)), h.inverse())
    for controller in (PID(kp=0.0), IMCController(model, reference=np.zeros(2)),
                       FeedforwardPID(model, kp=0.0, reference=np.zeros(2))):
        controller.step(0.0, 0.0)
        CompiledStepper.of(controller).step(0.0, 0.0)
