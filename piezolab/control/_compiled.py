"""numba kernels of the compiled closed loop: plant, rated-range clamp and controllers in one loop.

The co-located executor's per-sample Python loop (``y = measure(); u = step(y, r);
check; apply``) costs microseconds a sample; :func:`closed_loop` runs the same loop in
machine code, block by block, with the same arithmetic in the same order, so it gives
the same trajectory bit for bit (tests/unit/test_compiled_loop.py). The remote loop's
two ends are one kernel call per step each: :func:`remote_frame_step` on the stage,
:func:`client_step` on the controller's side, which runs the co-located loop's row of
controllers (:func:`_row_commands`), so both placements give the same commands. The controllers'
Python classes stay the reference implementation; the kernels here mirror them line by
line, so change both together.

**A compiled controller** (built by :mod:`piezolab.control.compiled`) is ``N_FLOAT_SLOTS``
float64 arrays and ``N_INT_SLOTS`` int64 arrays; the controllers of all loop axes are
concatenated into one flat buffer of each with its slot offsets, ``F`` = (float buffer,
offsets) and ``I`` = (int buffer, offsets); axis c's slot s is number
``c * N_FLOAT_SLOTS + s`` (:func:`_s`), so one kernel serves any mix of controller types
on the axes. The slots an IMC uses:

- ``F_*``: the filter F (b, a, z); ``P1_*``, ``PH_*``, ``P2_*``: Ĝ_p = L̂2′ Ĥ L̂1′;
  ``C2_*``, ``CH_*``, ``C1_*``: G_c = L̂1⁻¹ Ĥ⁻¹ L̂2⁻¹ with saved copies of the states
  (``*_ZS``, ``CH_SS``) for the back-calculation at clamped samples;
- ``REF`` the stored reference, ``CFG`` constants, ``ST`` float state, ``I_CFG`` integer
  constants, ``I_ST`` integer state (``IST_*``).

A PID uses only ``CFG`` = [kp, ki, kd, bias, u_min, u_max], ``ST`` = [I, e_prev] and
``I_ST``; a feedforward-PID the G_c slots, ``REF``, ``CFG`` = [kp, ki, kd, u_min, u_max]
and ``ST`` = [I, e_prev, u_ff, s2, s1].

**Hysteresis blocks** are (kind, P, S, L): constants, state, sizes, one flat array each
(see :func:`_hysteresis_step` for the layouts), stepped with the kernels of
:mod:`piezolab.control._stepping` on views of P and S.

Cache caveat: numba's on-disk cache notices edits to this file only. The kernels called
here from :mod:`piezolab.control._stepping`, :mod:`piezolab.plants._kernels`,
:mod:`piezolab.plants._zoo_kernels`, :mod:`piezolab.models.hysteresis_models` and :mod:`piezolab.hysteresis` (the
models' Bouc–Wen increment) are compiled into these; after editing one of those, touch this file (the bit-for-bit tests fail on a stale kernel).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from piezolab.control._stepping import (_bouc_wen_forward_step, _bouc_wen_inverse_step, _gpi_forward_step,
                                        _gpi_inverse_step, _lti_step, _nn_step)
from piezolab.plants._kernels import cc_run, xt_run
from piezolab.plants._zoo_kernels import zoo_run

# controller kinds
PID, IMC, FF_PID = 1, 2, 3
# hysteresis block kinds
BW_FORWARD, BW_INVERSE, GPI_FORWARD, GPI_INVERSE, NN = 1, 2, 3, 4, 5
# plant kernels: xt-stage, cc-actuator (and the cc zoo), the plant zoo
XT_PLANT, CC_PLANT, ZOO_PLANT = 0, 1, 2

# float slots of one controller
(F_B, F_A, F_Z,
 P1_B, P1_A, P1_Z, PH_P, PH_S, P2_B, P2_A, P2_Z,
 C2_B, C2_A, C2_Z, C2_ZS, CH_P, CH_S, CH_SS, C1_B, C1_A, C1_Z, C1_ZS,
 REF, CFG, ST) = range(25)
N_FLOAT_SLOTS = 25
# int slots of one controller
I_CFG, I_ST, PH_L, CH_L = range(4)
N_INT_SLOTS = 4
# I_CFG entries (IMC, ff-PID)
ICFG_PREVIEW, ICFG_TWO_DOF, ICFG_H_KIND, ICFG_H_INV_KIND = 0, 1, 2, 3
# I_ST entries: IST_FLAG is the IMC's "first step" and the PIDs' "has a previous error"
IST_FLAG, IST_TRACKING, IST_K, IST_SATURATED, IST_HAS_REF = 0, 1, 2, 3, 4
N_INT_STATE = 5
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


# --------------------------------------------------------------------------- blocks


@njit(cache=True, inline="always")
def _s(slots, i):
    """Slot i of a (buffer, offsets) pair: a view, so kernels update the state in place.

    (One flat buffer rather than a tuple of arrays: indexing a tuple with a run-time index
    copies the whole tuple each time, which cost microseconds a sample.)
    """
    buffer, offsets = slots
    return buffer[offsets[i]:offsets[i + 1]]


@njit(cache=True, inline="always")
def _hysteresis_step(kind, p, s, lay, x):
    """One sample of a hysteresis block (forward or inverse) in its flat form.

    BW (both ways): p = [d, α·d, β, γ], s = [w1 or x, h, v]. GPI forward: lay = [n_r, n_c],
    p = [linear, scale, r, w, coefs]; inverse: p = [scale, p′₀, r′, w′, coefs]; s = the
    play outputs. NN: lay = [backlash, n_r, m+1, n_hidden, n], p = [bias, r, op_w, x_mean,
    x_scale, w_hidden (row by row), b_hidden, w_out, c], s = [op_y, prev, xh, ph, oh].
    """
    if kind == BW_FORWARD:
        return _bouc_wen_forward_step(p, s, x)
    if kind == BW_INVERSE:
        return _bouc_wen_inverse_step(p, s, x)
    if kind == GPI_FORWARD or kind == GPI_INVERSE:
        nr, nc = lay[0], lay[1]
        r, w, coefs = p[2:2 + nr], p[2 + nr:2 + 2 * nr], p[2 + 2 * nr:2 + 2 * nr + nc]
        if kind == GPI_FORWARD:
            return _gpi_forward_step(r, w, p[0], coefs, p[1], s, x)
        return _gpi_inverse_step(coefs, p[0], r, w, p[1], s, x)
    backlash, nr, m1, nh, n = lay[0], lay[1], lay[2], lay[3], lay[4]
    a = 1
    r, op_w = p[a:a + nr], p[a + nr:a + 2 * nr]
    a += 2 * nr
    x_mean, x_scale = p[a:a + 2 * m1], p[a + 2 * m1:a + 4 * m1]
    a += 4 * m1
    w_hidden = p[a:a + nh * 2 * m1]
    a += nh * 2 * m1
    b_hidden, w_out, c = p[a:a + nh], p[a + nh:a + 2 * nh], p[a + 2 * nh:a + 2 * nh + n]
    op_y, prev, xh, ph, oh = s[:nr], s[nr:nr + 1], s[nr + 1:nr + 1 + m1], s[nr + 1 + m1:nr + 1 + 2 * m1], \
        s[nr + 1 + 2 * m1:nr + 1 + 2 * m1 + n]
    return _nn_step(x, backlash != 0, r, op_w, op_y, prev, xh, ph, x_mean, x_scale, w_hidden, b_hidden, w_out, c,
                    oh, p[0])


@njit(cache=True)
def _trial(kind, p, s, saved, lay, x, target):
    s[:] = saved
    return _hysteresis_step(kind, p, s, lay, x) - target


@njit(cache=True)
def _solve_input(kind, p, s, saved, lay, target, x0, y0):
    """:func:`piezolab.control._stepping.solve_input` (slope 1, tol 1e−13) on a flat block."""
    slope, tol = 1.0, 1e-13
    lo, f_lo = x0, y0 - target
    if f_lo == 0.0:
        _trial(kind, p, s, saved, lay, x0, target)
        return x0
    step = -f_lo / slope
    hi = x0 + step
    f_hi = _trial(kind, p, s, saved, lay, hi, target)
    bracketed = False
    for _ in range(60):
        if f_hi * f_lo <= 0.0:
            bracketed = True
            break
        lo, f_lo = hi, f_hi
        step *= 2.0
        hi = x0 + step
        f_hi = _trial(kind, p, s, saved, lay, hi, target)
    if not bracketed:
        _trial(kind, p, s, saved, lay, hi, target)
        return hi
    side, mid = 0, hi
    for _ in range(200):
        if f_hi == 0.0:
            mid = hi
            break
        mid = (lo * f_hi - hi * f_lo) / (f_hi - f_lo)
        f_mid = _trial(kind, p, s, saved, lay, mid, target)
        if f_mid == 0.0 or abs(hi - lo) <= tol * (1.0 + abs(mid)):
            break
        if f_mid * f_hi > 0.0:
            hi, f_hi = mid, f_mid
            if side == -1:
                f_lo *= 0.5
            side = -1
        else:
            lo, f_lo = mid, f_mid
            if side == 1:
                f_hi *= 0.5
            side = 1
    _trial(kind, p, s, saved, lay, mid, target)
    return mid


@njit(cache=True, inline="always")
def _set_steady(b, a, z, gain, x):
    """:meth:`LTIBlock.set_steady` (``gain`` = its static gain, computed once in Python)."""
    y = gain * x
    last = b.shape[0] - 1
    z[last - 1] = x * b[last] - y * a[last]
    for i in range(last - 2, -1, -1):
        z[i] = z[i + 1] + x * b[i + 1] - y * a[i + 1]


@njit(cache=True, inline="always")
def _ahead(ref, ist, preview, r):
    """:meth:`PreviewReference._ahead`."""
    if ist[IST_TRACKING] == 0:
        return r
    i = ist[IST_K] + preview
    ist[IST_K] += 1
    return ref[i] if i < ref.shape[0] else ref[ref.shape[0] - 1]


@njit(cache=True, inline="always")
def _inverse_chain_step(F, I, o, q, target, st, j):
    """:meth:`InverseChain.step`; s2, s1 go to st[j], st[j + 1]."""
    _s(F, o + C2_ZS)[:] = _s(F, o + C2_Z)
    _s(F, o + CH_SS)[:] = _s(F, o + CH_S)
    _s(F, o + C1_ZS)[:] = _s(F, o + C1_Z)
    s2 = _lti_step(_s(F, o + C2_B), _s(F, o + C2_A), _s(F, o + C2_Z), target)
    s1 = _hysteresis_step(_s(I, q + I_CFG)[ICFG_H_INV_KIND], _s(F, o + CH_P), _s(F, o + CH_S), _s(I, q + CH_L), s2)
    st[j], st[j + 1] = s2, s1
    return _lti_step(_s(F, o + C1_B), _s(F, o + C1_A), _s(F, o + C1_Z), s1)


@njit(cache=True)
def _back_calculate(F, I, o, q, u, st, j):
    """:meth:`InverseChain.back_calculate`: redo the last step so that it returns u."""
    z1 = _s(F, o + C1_Z)
    z1[:] = _s(F, o + C1_ZS)
    s1 = (u - z1[0]) / _s(F, o + C1_B)[0]
    _lti_step(_s(F, o + C1_B), _s(F, o + C1_A), z1, s1)
    s2 = _solve_input(_s(I, q + I_CFG)[ICFG_H_INV_KIND], _s(F, o + CH_P), _s(F, o + CH_S), _s(F, o + CH_SS), _s(I, q + CH_L),
                      s1, st[j], st[j + 1])
    z2 = _s(F, o + C2_Z)
    z2[:] = _s(F, o + C2_ZS)
    target = (s2 - z2[0]) / _s(F, o + C2_B)[0]
    _lti_step(_s(F, o + C2_B), _s(F, o + C2_A), z2, target)


@njit(cache=True, inline="always")
def _model_chain_step(F, I, o, q, u):
    """:meth:`ModelChain.step`: Ĝ_p with u(k), returning the model's y(k + 1)."""
    w1 = _lti_step(_s(F, o + P1_B), _s(F, o + P1_A), _s(F, o + P1_Z), u)
    w2 = _hysteresis_step(_s(I, q + I_CFG)[ICFG_H_KIND], _s(F, o + PH_P), _s(F, o + PH_S), _s(I, q + PH_L), w1)
    return _lti_step(_s(F, o + P2_B), _s(F, o + P2_A), _s(F, o + P2_Z), w2)


# --------------------------------------------------------------------------- controllers


@njit(cache=True, inline="always")
def _pid_step(cfg, st, ist, y, r):
    """:meth:`PID.step` (docs/stage-protocol.md §14 gives the order of operations)."""
    error = r - y
    derivative = 0.0 if ist[IST_FLAG] == 0 else error - st[1]
    st[1] = error
    ist[IST_FLAG] = 1
    integral = st[0] + error
    u = cfg[3] + cfg[0] * error + cfg[1] * integral + cfg[2] * derivative
    if u > cfg[5]:
        u = cfg[5]
        if error < 0:
            st[0] = integral
    elif u < cfg[4]:
        u = cfg[4]
        if error > 0:
            st[0] = integral
    else:
        st[0] = integral
    return u


@njit(cache=True, inline="always")
def _imc_step(F, I, o, q, y, r):
    """:meth:`IMCController.step`; (u, False) where the Python class raises (NaN from G_c)."""
    cfg, st, icfg, ist = _s(F, o + CFG), _s(F, o + ST), _s(I, q + I_CFG), _s(I, q + I_ST)
    d_m = y - st[0]
    ahead = _ahead(_s(F, o + REF), ist, icfg[ICFG_PREVIEW], r)
    fb, fa, fz = _s(F, o + F_B), _s(F, o + F_A), _s(F, o + F_Z)
    if icfg[ICFG_TWO_DOF] == 1:
        if ist[IST_FLAG] == 1:
            _set_steady(fb, fa, fz, cfg[2], d_m)
        target = ahead - _lti_step(fb, fa, fz, d_m)
    else:
        x = ahead - d_m
        if ist[IST_FLAG] == 1:
            _set_steady(fb, fa, fz, cfg[2], x)
        target = _lti_step(fb, fa, fz, x)
    ist[IST_FLAG] = 0
    u = _inverse_chain_step(F, I, o, q, target, st, 2)
    u_min, u_max = cfg[0], cfg[1]
    if u > u_max or u < u_min:
        u = u_max if u > u_max else u_min
        _back_calculate(F, I, o, q, u, st, 2)
        ist[IST_SATURATED] += 1
    elif u != u:
        return u, False
    st[0] = _model_chain_step(F, I, o, q, u)
    st[1] = d_m
    return u, True


@njit(cache=True, inline="always")
def _ff_pid_step(F, I, o, q, y, r):
    """:meth:`FeedforwardPID.step`; (u, False) where the Python class raises."""
    cfg, st, icfg, ist = _s(F, o + CFG), _s(F, o + ST), _s(I, q + I_CFG), _s(I, q + I_ST)
    ahead = _ahead(_s(F, o + REF), ist, icfg[ICFG_PREVIEW], r)
    u_ff = _inverse_chain_step(F, I, o, q, ahead, st, 3)
    error = r - y
    derivative = 0.0 if ist[IST_FLAG] == 0 else error - st[1]
    st[1] = error
    ist[IST_FLAG] = 1
    integral = st[0] + error
    u = u_ff + cfg[0] * error + cfg[1] * integral + cfg[2] * derivative
    if u > cfg[4]:
        u = cfg[4]
        if error < 0:
            st[0] = integral
    elif u < cfg[3]:
        u = cfg[3]
        if error > 0:
            st[0] = integral
    elif u != u:
        return u, False
    else:
        st[0] = integral
    st[2] = u_ff
    return u, True


@njit(cache=True, inline="always")
def controller_step(kind, F, I, c, y, r):
    """u(k) of loop axis c's controller for y(k), r(k); False: the controller failed (NaN)."""
    o, q = c * N_FLOAT_SLOTS, c * N_INT_SLOTS
    if kind == PID:
        return _pid_step(_s(F, o + CFG), _s(F, o + ST), _s(I, q + I_ST), y, r), True
    if kind == IMC:
        return _imc_step(F, I, o, q, y, r)
    return _ff_pid_step(F, I, o, q, y, r)


@njit(cache=True)
def step_controller(kind, f_buffer, f_offsets, i_buffer, i_offsets, y, r):
    """:func:`controller_step` of one controller, called from Python.

    The slots come as four arrays rather than two tuples: numba types array arguments in
    C but tuples in Python, which made the call cost more than the step.
    """
    return controller_step(kind, (f_buffer, f_offsets), (i_buffer, i_offsets), 0, y, r)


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
