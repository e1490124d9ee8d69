"""numba kernels of the compiled closed loop: plant, rated-range clamp and controllers in one loop.

The co-located executor's per-sample Python loop (``y = measure(); u = step(y, r);
check; apply``) costs microseconds a sample; :func:`closed_loop` runs the same loop in
machine code, block by block, with the same arithmetic in the same order, so it gives
the same trajectory bit for bit (tests/unit/test_compiled_loop.py). The remote loop's
two ends are one kernel call per step each: :func:`remote_frame_step` on the stage,
:func:`client_step` on the controller's side, which runs the co-located loop's row of
controllers (:func:`_row_commands`), so both placements give the same commands.

**Controllers** are stepped with :func:`~piezolab.control._stepping.controller_step`, whose
per-kind steps their Python ``step`` runs too (one implementation; the slot layout of a compiled
controller, ``F`` and ``I``, is described in :mod:`piezolab.control._stepping` and
re-exported here). The loops concatenate the controllers of all their axes into one flat
buffer of each (:func:`~piezolab.control._stepping.flat`), axis c's slot s being number
``c * N_FLOAT_SLOTS + s``, so one kernel serves any mix of controller types on the axes.

Cache caveat: numba's on-disk cache notices edits to this file only. The kernels called
(some inlined) here from :mod:`piezolab.control._stepping` (the controllers' and blocks'), :mod:`piezolab.plants._kernels`,
:mod:`piezolab.plants._zoo_kernels`, :mod:`piezolab.models.hysteresis_models` and :mod:`piezolab.hysteresis` (the
models' Bouc–Wen increment, the Preisach steps ``kp_step`` and ``kp_inverse_step``) are compiled into these; after
editing one of those, touch this file (the bit-for-bit tests fail on a stale kernel).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

# The controllers' kernels and their slot layout (re-exported: piezolab.control.compiled reads them here).
from piezolab.control._stepping import (  # noqa: F401
    PID, IMC, FF_PID, BW_FORWARD, BW_INVERSE, GPI_FORWARD, GPI_INVERSE, NN, PREISACH_FORWARD, PREISACH_INVERSE, F_B,
    F_A, F_Z, P1_B, P1_A, P1_Z, PH_P, PH_S, P2_B, P2_A, P2_Z, C2_B, C2_A, C2_Z, C2_ZS, CH_P, CH_S, CH_SS, C1_B,
    C1_A, C1_Z, C1_ZS, REF, CFG, ST, N_FLOAT_SLOTS, I_CFG, I_ST, PH_L, CH_L, N_INT_SLOTS, ICFG_PREVIEW,
    ICFG_TWO_DOF, ICFG_H_KIND, ICFG_H_INV_KIND, IST_FLAG, IST_TRACKING, IST_K, IST_SATURATED, IST_HAS_REF,
    IST_FAULT, N_INT_STATE, FAULT_NONE, FAULT_INPUT, FAULT_NAN, _s, controller_step,
)
from piezolab.plants._kernels import cc_run, xt_run
from piezolab.plants._zoo_kernels import zoo_run

# plant kernels: xt-stage, cc-actuator (and the cc zoo), the plant zoo
XT_PLANT, CC_PLANT, ZOO_PLANT = 0, 1, 2
# the loop's progress array (kept between blocks); LOOP_ROWS and LOOP_FAULT_AXIS: the remote client's;
# LOOP_STOP: set (to 1) by another thread to stop the co-located loop at its next stop check;
# LOOP_CHECKED: the rows done at the co-located loop's last stop check (written by the kernel)
LOOP_K, LOOP_HOLDING, LOOP_PRE_SAMPLES, LOOP_PRE_STATE, LOOP_ROWS, LOOP_FAULT_AXIS, LOOP_STOP, LOOP_CHECKED = range(8)
N_PROGRESS = 8
# the co-located loop checks LOOP_STOP every this many samples: 1 ms of stage time at 30 kHz
STOP_CHECK_SAMPLES = 30
PRE_MOVING, PRE_SETTLED, PRE_TIMEOUT = 0, 1, 2
# closed_loop's status
OK, COMMAND_FAULT, CONTROLLER_FAULT, STOPPED = 0, 1, 2, 3
# a remote loop's control array (the stage's step counters, shared by the kernels and the executor)
CTL_OPEN, CTL_GENERATION, CTL_COLUMN, CTL_NOISE_POS, CTL_STEPS = 0, 1, 2, 3, 4
N_CONTROL = 5
# remote_frame_step's status
STEP_OK, STEP_CLAMPED, STEP_DECLINED = 0, 1, 2
# client_step's status when it sends nothing (otherwise it returns the rows recorded, >= 1)
CLIENT_DONE, CLIENT_LAYOUT, CLIENT_FAULT = 0, -1, -2
# client_step's packed arguments: the pieces of its int64 and float64 arrays
(CI_KINDS, CI_F_OFFSETS, CI_I_OFFSETS, CI_I_BUFFER, CI_PROGRESS, CI_IN_BAND, CI_REPLY_POSITIONS,
 CI_REQUEST_POSITIONS, CI_REPLY_PREFIX, CI_CONSTANTS) = range(10)
N_CLIENT_INT_PIECES = 10
CF_F_BUFFER, CF_TARGETS, CF_R_USED, CF_YS, CF_CONSTANTS = range(5)
N_CLIENT_FLOAT_PIECES = 5
# remote_frame_step's packed arguments
RI_LOOP_AXES, RI_GUARD_COUNTS, RI_SOURCES, RI_SOURCE_AXES, RI_CONTROL, RI_PREFIX, RI_CONSTANTS = range(7)
N_REMOTE_INT_PIECES = 7
RF_COMMAND, RF_LAST_APPLIED, RF_R_USED, RF_U1, RF_OUT1, RF_CONSTANTS = range(6)
N_REMOTE_FLOAT_PIECES = 6
# record sources other than a row of the plant's output
SOURCE_REFERENCE, SOURCE_COMMAND = -1, -2


@njit(cache=True, inline="always")
def _start_reference(I, c):
    """:func:`tracking.begin_reference`: follow the stored reference from its sample 0."""
    ist = _s(I, c * N_INT_SLOTS + I_ST)
    if ist[IST_HAS_REF] == 1:
        ist[IST_TRACKING] = 1
        ist[IST_K] = 0


# --------------------------------------------------------------------------- the loop


@njit(cache=True, inline="always")
def _preposition_update(ys, targets, band, hold_samples, max_samples, in_band, progress):
    """:meth:`PrePositioner.update` on ``ys``, y(k) of the loop axes; True when pre-positioning is over."""
    if progress[LOOP_PRE_STATE] != PRE_MOVING:
        return True
    settled = True
    for c in range(ys.shape[0]):
        if abs(ys[c] - targets[c]) <= band:
            in_band[c] += 1
        else:
            in_band[c] = 0
        if in_band[c] < hold_samples:
            settled = False
    if settled:
        progress[LOOP_PRE_STATE] = PRE_SETTLED
    elif progress[LOOP_PRE_SAMPLES] >= max_samples:
        progress[LOOP_PRE_STATE] = PRE_TIMEOUT
    else:
        progress[LOOP_PRE_SAMPLES] += 1
        return False
    return True


@njit(cache=True, inline="always")
def _row_commands(kinds, F, I, ys, reference, k, holding, progress, targets, band, hold_samples, max_samples,
                  in_band, r_used, out, out_index):
    """The controllers' row at sample k of a loop, from ``ys`` = y(k) of the loop axes: both placements' logic.

    :class:`piezolab.control.tracking.LoopRows` in numba (the Python loops run that class).

    While ``holding`` (pre-positioning), the :class:`PrePositioner` update first (its
    counters in ``progress``, ``in_band``); at k = 0, once not holding, the controllers
    start their stored references; then loop axis c's controller steps on (y(k), r) with
    r its target while holding, else ``reference[k, c]`` (kept in ``r_used[c]``), and its
    command goes to ``out[out_index[c]]``. Returns (status, axis, value, holding): ``OK``,
    or ``CONTROLLER_FAULT`` with loop axis c and its NaN (the other axes' commands may be
    written; nothing is to be applied).
    """
    if holding and _preposition_update(ys, targets, band, hold_samples, max_samples, in_band, progress):
        holding = False  # settled (or timed out): this instant is k = 0
    n_loop = ys.shape[0]
    if k == 0 and not holding:
        for c in range(n_loop):
            _start_reference(I, c)
    for c in range(n_loop):
        r = targets[c] if holding else reference[k, c]
        r_used[c] = r
        u, ok = controller_step(kinds[c], F, I, c, ys[c], r)
        if not ok:
            return CONTROLLER_FAULT, c, u, holding
        out[out_index[c]] = u
    return OK, -1, 0.0, holding


@njit(cache=True, inline="always")
def _apply_and_record(plant_kind, params, state, noise, pos, sat_call, sat_total, low, high, loop_axes, command,
                      last_applied, guard_counts, record, column, sources, source_axes, r_used, u1, out1):
    """Check, clamp and apply one row of commands; record it in ``record[:, column]``.

    The :class:`~services.stage.safety.CommandGuard` rules: a non-finite command on any
    axis is a fault (nothing applied: returns ``COMMAND_FAULT``, the stage axis and the
    value); otherwise each command is clamped to [low, high] as ``np.clip`` does (kept
    unless strictly outside), counted in ``guard_counts`` when clamped, and the row goes
    to the plant kernel (``u1``, ``out1``: one-row buffers) at noise column ``pos``.
    """
    na = state.shape[0]
    for j in range(na):
        if not math.isfinite(command[j]):
            return COMMAND_FAULT, j, command[j]
    for j in range(na):
        value = command[j]
        clamped = value
        if clamped < low:
            clamped = low
        if clamped > high:
            clamped = high
        if clamped != value:
            guard_counts[j] += 1
        u1[0, j] = clamped
    if plant_kind == XT_PLANT:
        xt_run(u1, params, state, noise, pos, out1, sat_call, sat_total)
    elif plant_kind == ZOO_PLANT:
        zoo_run(u1, params, state, noise, pos, out1, sat_call, sat_total)
    else:
        cc_run(u1, params, state, noise, pos, out1, sat_call, sat_total)
    for j in range(na):
        last_applied[j] = u1[0, j]
    for m in range(sources.shape[0]):
        source = sources[m]
        if source == SOURCE_REFERENCE:
            record[m, column] = r_used[source_axes[m]]
        elif source == SOURCE_COMMAND:
            record[m, column] = command[loop_axes[source_axes[m]]]
        else:
            record[m, column] = out1[source, 0]
    return OK, -1, 0.0


@njit(cache=True, inline="always")
def _remote_row(plant_kind, params, state, noise, sat_call, sat_total, low, high, loop_axes, command, last_applied,
                guard_counts, record, sources, source_axes, r_used, u1, out1, control, values):
    """One row of a remote loop: u(k) of the loop axes from ``values`` (loop order) applied and recorded.

    The record column and the noise column are ``control``'s (``CTL_COLUMN``,
    ``CTL_NOISE_POS``), bumped with ``CTL_STEPS`` when the row is applied. Returns
    (status, axis, value, clamped): :func:`_apply_and_record`'s triple and the samples
    clamped in this row.
    """
    for c in range(loop_axes.shape[0]):
        command[loop_axes[c]] = values[c]
    clamped_before = 0
    for j in range(guard_counts.shape[0]):
        clamped_before += guard_counts[j]
    column, pos = control[CTL_COLUMN], control[CTL_NOISE_POS]
    status, axis, value = _apply_and_record(plant_kind, params, state, noise, pos, sat_call, sat_total, low, high,
                                            loop_axes, command, last_applied, guard_counts, record, column, sources,
                                            source_axes, r_used, u1, out1)
    clamped = -clamped_before
    for j in range(guard_counts.shape[0]):
        clamped += guard_counts[j]
    if status == OK:
        control[CTL_COLUMN] = column + 1
        control[CTL_NOISE_POS] = pos + 1
        control[CTL_STEPS] += 1
    return status, axis, value, clamped


@njit(cache=True)
def apply_row(plant_kind, params, state, noise, sat_call, sat_total, low, high, loop_axes, command, last_applied,
              guard_counts, record, sources, source_axes, r_used, u1, out1, control, values):
    """:func:`_remote_row` called from Python (the executor's general path); then y(k+1) is in ``state``.

    The caller has made room: a record column and a noise column free at ``control``'s.
    """
    return _remote_row(plant_kind, params, state, noise, sat_call, sat_total, low, high, loop_axes, command,
                       last_applied, guard_counts, record, sources, source_axes, r_used, u1, out1, control, values)


@njit(cache=True)
def remote_frame_step(params, state, noise, sat_call, sat_total, ints, floats, record, generation, request, reply):
    """A remote loop's step from the request's bytes to the reply's, in one call (the stage's hot path).

    The plant's arrays (``params`` … ``sat_total``) and the row's, packed (a numba call
    unboxes each array argument, which costs several times more when the caches have gone
    cold between steps): ``ints`` starts with the offsets of its ``RI_*`` pieces then of
    ``floats``' ``RF_*`` pieces (:func:`_piece`), the arrays of :func:`_remote_row`, the
    request's ``RI_PREFIX`` and the constants (``RI_CONSTANTS``: plant kernel, measurement
    column, the prefix's length; ``RF_CONSTANTS``: the rated range).

    ``request``: a step frame's bytes; it is this loop's when it has the prefix's bytes
    (header and columns, docs/stage-protocol.md §13) and one float64 word per loop axis
    after them, u(k) in loop order. ``reply``: a copy of the reply frame to write y(k+1) of
    every plant axis into, its last words. Returns ``STEP_OK``, ``STEP_CLAMPED`` (applied,
    a command clamped: the caller counts it), or ``STEP_DECLINED`` having done nothing:
    the loop is not open, ``generation`` is not the control's (the record or noise buffer
    bound with this call was replaced), the frame is another, a command is not finite, no
    record or noise column is free. The caller's general path then does or refuses the step
    and reports the errors.

    Called without the executor's lock: a numba call without ``nogil`` holds the GIL from
    its first instruction to its last, so no Python thread sees it half done, and the
    executor closes the loop (``CTL_OPEN`` = 0) or replaces a buffer (``CTL_GENERATION``
    bumped first) between two such calls.
    """
    fh = N_REMOTE_INT_PIECES + 1  # where floats' offsets start in ints' head
    control = _piece(ints, ints, RI_CONTROL)
    if control[CTL_OPEN] == 0 or control[CTL_GENERATION] != generation:
        return STEP_DECLINED
    constants, loop_axes = _piece(ints, ints, RI_CONSTANTS), _piece(ints, ints, RI_LOOP_AXES)
    n_prefix, n_loop = constants[2], loop_axes.shape[0]
    prefix = _piece(ints, ints, RI_PREFIX)
    if len(request) != n_prefix + 8 * n_loop:
        return STEP_DECLINED
    for i in range(n_prefix):
        if request[i] != prefix[i]:
            return STEP_DECLINED
    if control[CTL_COLUMN] >= record.shape[1] or control[CTL_NOISE_POS] >= noise.shape[1]:
        return STEP_DECLINED
    words = np.frombuffer(request, np.float64)
    values = words[words.shape[0] - n_loop:]
    for c in range(n_loop):
        if not math.isfinite(values[c]):
            return STEP_DECLINED  # the general path faults the loop and says why
    rated = _piece(floats, ints[fh:], RF_CONSTANTS)
    na = state.shape[0]
    u1 = _piece(floats, ints[fh:], RF_U1).reshape((1, na))
    out1 = _piece(floats, ints[fh:], RF_OUT1).reshape((-1, 1))
    status, _, _, clamped = _remote_row(
        constants[0], params, state, noise, sat_call, sat_total, rated[0], rated[1], loop_axes,
        _piece(floats, ints[fh:], RF_COMMAND), _piece(floats, ints[fh:], RF_LAST_APPLIED),
        _piece(ints, ints, RI_GUARD_COUNTS), record, _piece(ints, ints, RI_SOURCES), _piece(ints, ints, RI_SOURCE_AXES),
        _piece(floats, ints[fh:], RF_R_USED), u1, out1, control, values)
    if status != OK:
        return STEP_DECLINED
    out = np.frombuffer(reply, np.float64)
    first = out.shape[0] - na
    meas_index = constants[1]
    for j in range(na):
        out[first + j] = state[j, meas_index]
    return STEP_CLAMPED if clamped else STEP_OK


@njit(cache=True, inline="always")
def _piece(buffer, head, j):
    """Piece j of a packed argument: ``buffer[head[j]:head[j + 1]]`` (see :data:`N_CLIENT_INT_PIECES`)."""
    return buffer[head[j]:head[j + 1]]


@njit(cache=True)
def client_step(ints, floats, reference, record, request, reply):
    """The controller side of a remote loop's step, from the reply's bytes to the next request's (one call).

    ``ints`` and ``floats`` are the step's arrays packed (a numba call unboxes each array
    argument, which costs several times more when the caches have gone cold between steps):
    ``ints`` starts with the offsets of its ``CI_*`` pieces then of ``floats``' ``CF_*``
    pieces (:func:`_piece`); the pieces are the controllers' slots (``CI_KINDS``,
    ``CI_I_OFFSETS``, ``CI_I_BUFFER``, ``CF_F_BUFFER`` with ``CI_F_OFFSETS``), the loop's
    ``progress``, pre-positioning's ``targets``, ``in_band`` and constants
    (``CI_CONSTANTS``: hold samples, max samples, reply length; ``CF_CONSTANTS``: band),
    ``r_used``, ``ys`` (y(k) of the loop axes) and the frames' layouts.

    ``reply``: the bytes of the frame that brought y(k): it is in the learnt layout when
    it is the reply length long and starts with the ``CI_REPLY_PREFIX`` bytes, y of loop
    axis c in its float64 word ``CI_REPLY_POSITIONS[c]``; empty: ``ys`` already holds y(k)
    (the first step, or a reply the caller decoded). Then :func:`_row_commands`, as the
    co-located loop runs it, writes u(k) of loop axis c into word ``CI_REQUEST_POSITIONS[c]``
    of ``request`` (the next request's bytes), and column ``LOOP_ROWS`` of ``record`` gets
    r(k), u(k), y(k) (rows c, n + c, 2n + c). Returns the rows recorded (>= 1; send
    ``request``), or, having sent nothing: ``CLIENT_DONE`` (the reference is over),
    ``CLIENT_LAYOUT`` (another layout: decode it, fill ``ys``, call again with no bytes),
    ``CLIENT_FAULT`` (loop axis ``progress[LOOP_FAULT_AXIS]``'s controller gave NaN).
    """
    fh = N_CLIENT_INT_PIECES + 1  # where floats' offsets start in ints' head
    ys = _piece(floats, ints[fh:], CF_YS)
    constants = _piece(ints, ints, CI_CONSTANTS)
    n_loop = ys.shape[0]
    if len(reply) > 0:
        prefix = _piece(ints, ints, CI_REPLY_PREFIX)
        n_prefix = prefix.shape[0]
        if len(reply) != constants[2] or n_prefix == 0:
            return CLIENT_LAYOUT
        for i in range(n_prefix):
            if reply[i] != prefix[i]:
                return CLIENT_LAYOUT
        words = np.frombuffer(reply, np.float64)
        positions = _piece(ints, ints, CI_REPLY_POSITIONS)
        for c in range(n_loop):
            ys[c] = words[positions[c]]
    progress = _piece(ints, ints, CI_PROGRESS)
    k = progress[LOOP_K]
    if k >= reference.shape[0]:
        return CLIENT_DONE
    F = (_piece(floats, ints[fh:], CF_F_BUFFER), _piece(ints, ints, CI_F_OFFSETS))
    I = (_piece(ints, ints, CI_I_BUFFER), _piece(ints, ints, CI_I_OFFSETS))
    r_used = _piece(floats, ints[fh:], CF_R_USED)
    request_positions = _piece(ints, ints, CI_REQUEST_POSITIONS)
    out = np.frombuffer(request, np.float64)
    status, axis, _, holding = _row_commands(_piece(ints, ints, CI_KINDS), F, I, ys, reference, k,
                                             progress[LOOP_HOLDING] == 1, progress, _piece(floats, ints[fh:], CF_TARGETS),
                                             _piece(floats, ints[fh:], CF_CONSTANTS)[0], constants[0], constants[1],
                                             _piece(ints, ints, CI_IN_BAND), r_used, out, request_positions)
    if status != OK:
        progress[LOOP_FAULT_AXIS] = axis
        return CLIENT_FAULT
    rows = progress[LOOP_ROWS]
    for c in range(n_loop):
        record[c, rows] = r_used[c]
        record[n_loop + c, rows] = out[request_positions[c]]
        record[2 * n_loop + c, rows] = ys[c]
    progress[LOOP_ROWS] = rows + 1
    progress[LOOP_HOLDING] = 1 if holding else 0
    if not holding:
        progress[LOOP_K] = k + 1
    return rows + 1


@njit(cache=True, nogil=True)
def closed_loop(plant_kind, params, state, noise, noise_pos, sat_call, sat_total, meas_index,
                low, high, loop_axes, command, last_applied, guard_counts,
                kinds, F, I, reference, progress, targets, band, hold_samples, max_samples, in_band,
                record, row0, sources, source_axes, r_used, u1, out1, max_rows):
    """Run up to ``max_rows`` samples of the co-located loop; return (rows, status, axis, value).

    Per sample, as the executor's Python loop: y(k) = the plant's measurement; while
    pre-positioning, the :class:`PrePositioner` update (``targets``, ``band``, …,
    ``in_band``, ``progress``); at k = 0 the controllers start their stored references;
    u(k) = controller_step per loop axis (``command`` holds every axis: the others keep
    their last command); the whole row checked (non-finite: status ``COMMAND_FAULT`` with
    the stage axis and value, nothing applied) and clamped to [low, high] (``guard_counts``
    per stage axis); the plant kernel applies it (``u1``/``out1``: one-row buffers); the
    record row goes to column ``row0 + rows`` of ``record`` (row m: the plant's output row
    ``sources[m]``, or the reference / requested command of loop axis ``source_axes[m]``).
    Stops at the end of the reference, after ``max_rows`` samples, at a fault
    (``CONTROLLER_FAULT``: loop axis c's controller returned NaN) or, status ``STOPPED``,
    when another thread has set ``progress[LOOP_STOP]``: the kernel runs without the GIL,
    so it looks at that flag itself, on entry and every :data:`STOP_CHECK_SAMPLES` rows (1 ms
    of stage time at 30 kHz, whatever the block), first writing the rows done so far into
    ``progress[LOOP_CHECKED]`` (a stop set after that is seen at the next check).
    """
    n_loop = loop_axes.shape[0]
    total = reference.shape[0]
    k = progress[LOOP_K]
    holding = progress[LOOP_HOLDING] == 1
    rows = 0
    status, fault_axis, fault_value = OK, -1, 0.0
    ys = np.empty(n_loop)
    checked = progress[LOOP_CHECKED]
    while rows < max_rows and k < total:
        if rows == 0 or (checked + rows) % STOP_CHECK_SAMPLES == 0:  # and on entering each block
            progress[LOOP_CHECKED] = checked + rows
            if progress[LOOP_STOP] != 0:
                status = STOPPED
                break
        for c in range(n_loop):
            ys[c] = state[loop_axes[c], meas_index]
        status, fault_axis, fault_value, holding = _row_commands(
            kinds, F, I, ys, reference, k, holding, progress, targets, band, hold_samples, max_samples, in_band,
            r_used, command, loop_axes)
        if status != OK:
            break
        status, fault_axis, fault_value = _apply_and_record(
            plant_kind, params, state, noise, noise_pos + rows, sat_call, sat_total, low, high, loop_axes, command,
            last_applied, guard_counts, record, row0 + rows, sources, source_axes, r_used, u1, out1)
        if status != OK:
            break
        rows += 1
        if not holding:
            k += 1
    progress[LOOP_K] = k
    progress[LOOP_HOLDING] = 1 if holding else 0
    progress[LOOP_CHECKED] = checked + rows
    return rows, status, fault_axis, fault_value
