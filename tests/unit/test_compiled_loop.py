"""The compiled co-located loop gives the Python loop's record bit for bit (services/stage/executor.py).

Each case runs the same loop twice on the real simulated driver — once compiled
(piezolab.control.compiled.CompiledLoop), once stepped from Python (``compiled_loops=False``)
— and compares every recorded column, the telemetry frames, the outcome and the guard's
counters byte for byte.
"""

from __future__ import annotations

import numpy as np
import pytest

from piezolab.control import PID, FeedforwardPID, IMCController
from piezolab.control.compiled import compiled_form
from piezolab.control.compound import CompoundController
from piezolab.control.tracking import PrePositioner
from piezolab.models import LTIModel, SandwichModel
from piezolab.models.hysteresis_models import (BoucWenHysteresis, ExpandedInputNNHysteresis, GeneralizedPIHysteresis,
                                               PreisachHysteresis)
from piezolab.plants.xt_stage import XT_AXES
from piezolab.signals import design
from services.stage.driver import SimulatedStageDriver
from services.stage.executor import COMPILED_BLOCK_SAMPLES, Executor

FS = 30000.0
REFERENCE = design("xt_reference", {"n_samples": 2500}, FS).samples


def _sandwich(h, h_inverse) -> SandwichModel:
    a = XT_AXES["x"]
    return SandwichModel(LTIModel((0.0, a.b1), (1.0, -a.a1, -a.a2)), h,
                         LTIModel((0.0, a.e1, a.e2), (1.0, -a.c1, -a.c2)), h_inverse)


def _bouc_wen_model() -> SandwichModel:
    a = XT_AXES["x"]
    h = BoucWenHysteresis(a.d, a.alpha, a.beta, a.gamma)
    return _sandwich(h, h.inverse())


def _gpi_model() -> SandwichModel:
    h = GeneralizedPIHysteresis((0.3, 0.9, 1.8), (0.2, 0.1, 0.05), 3.5, (0.02, -0.003), 5.0)
    return _sandwich(h, h.inverse())


def _preisach_model() -> SandwichModel:
    """A discretised Preisach Ĥ (7 levels, 28 weights ≥ 0, p0 = 0.5) with its exact inverse: y(10 V) ≈ 43 µm."""
    levels = np.linspace(0.0, 9.0, 8)[:-1]
    h = PreisachHysteresis(tuple(levels), float(levels[1] - levels[0]),
                           tuple(float(w) for w in np.random.default_rng(3).uniform(0.0, 2.5, 28)), 0.5)
    return _sandwich(h, h.inverse())


def _network(operator: str, seed: int) -> ExpandedInputNNHysteresis:
    rng = np.random.default_rng(seed)
    m, nh = 2, 5
    return ExpandedInputNNHysteresis(
        operator, (0.0, 0.4, 0.8), (0.7, 0.2, 0.1), m, 2, tuple([2.0] * 6), tuple([1.5] * 6),
        tuple(tuple(rng.standard_normal(6) * 0.5) for _ in range(nh)), tuple(rng.standard_normal(nh) * 0.1),
        tuple(np.abs(rng.standard_normal(nh)) + 0.5), (0.3, -0.1), 0.05)


def _nn_model() -> SandwichModel:
    return _sandwich(_network("play", 1), _network("backlash_inverse", 2))


def _run(compiled: bool, controllers, reference, plant="xt-stage", **kwargs):
    telemetry, chunks = [], []
    executor = Executor(SimulatedStageDriver(plant, seed=0), compiled_loops=compiled,
                        on_telemetry=lambda columns, start: telemetry.append((start, columns)))
    outcome = executor.run_colocated(controllers, reference, reset=True,
                                     on_chunk=lambda columns, start: chunks.append((start, columns)), **kwargs)
    return executor, outcome, telemetry, chunks


def _assert_same(make_controllers, reference, compiled=True, **kwargs):
    """Run compiled and stepped with fresh controllers from ``make_controllers()``; compare everything."""
    controllers = make_controllers()
    assert all((compiled_form(c) is not None) == compiled for c in controllers.values())
    pre = kwargs.pop("preposition", None)
    a = _run(True, controllers, reference, preposition=pre() if pre else None, **kwargs)
    b = _run(False, make_controllers(), reference, preposition=pre() if pre else None, **kwargs)
    (ex_a, out_a, tel_a, chunks_a), (ex_b, out_b, tel_b, chunks_b) = a, b
    assert out_a == out_b
    assert [start for start, _ in chunks_a] == [start for start, _ in chunks_b]
    for (_, ca), (_, cb) in zip(chunks_a, chunks_b):
        assert list(ca) == list(cb)
        for name in ca:
            assert ca[name].tobytes() == cb[name].tobytes(), name
    # Telemetry: the same rows in both (the compiled loop's publisher may merge waiting blocks
    # into one frame), consecutive from row 0, each frame on a block's first row.
    for telemetry in (tel_a, tel_b):
        starts = [start for start, _ in telemetry]
        sizes = [len(next(iter(columns.values()))) for _, columns in telemetry]
        assert starts == [sum(sizes[:i]) for i in range(len(sizes))]
    if tel_a or tel_b:
        rows_a, rows_b = _columns(tel_a), _columns(tel_b)
        assert list(rows_a) == list(rows_b)
        for name in rows_a:
            assert rows_a[name].tobytes() == rows_b[name].tobytes(), name
    assert ex_a.guard.saturation_counts == ex_b.guard.saturation_counts
    assert ex_a.last_applied.tobytes() == ex_b.last_applied.tobytes()
    assert ex_a.driver.plant.saturation_counts == ex_b.driver.plant.saturation_counts
    assert ex_a.driver.measure().tobytes() == ex_b.driver.measure().tobytes()
    return out_a, chunks_a


def _columns(chunks):
    return {name: np.concatenate([c[name] for _, c in chunks]) for name in chunks[0][1]}


def test_pid_with_prepositioning_and_a_clamped_stretch_is_bit_for_bit():
    # Limits wider than the rated 0–10 V: the step to 56 µm (beyond the stroke) drives the command past 10 V, so the
    # stage's clamp (not the PID's) acts.
    reference = np.concatenate([np.full(1000, 20.0), np.full(800, 56.0), np.full(1200, 30.0)])[:, None]
    outcome, chunks = _assert_same(lambda: {"x": PID(kp=0.02, ki=0.02, kd=0.01, u_min=-5.0, u_max=20.0)}, reference,
                                   preposition=lambda: PrePositioner([15.0], max_samples=20_000),
                                   chunk_samples=700, telemetry_block=30)
    assert outcome.preposition_state == "settled" and outcome.preposition_samples > 30
    assert outcome.saturated["x"] > 10  # the clamp was exercised
    columns = _columns(chunks)
    assert np.any(columns["x.command"] > 10.0) and np.all(columns["x.applied"] <= 10.0)


@pytest.mark.parametrize("model", [_bouc_wen_model, _gpi_model, _preisach_model, _nn_model],
                         ids=["bouc_wen", "gpi", "preisach", "nn"])
@pytest.mark.parametrize("form", ["two_dof", "one_dof"])
def test_sandwich_imc_with_preview_and_prepositioning_is_bit_for_bit(model, form):
    sandwich = model()
    # The reference leaves the stroke for a while, so the IMC clamps and back-calculates.
    reference = REFERENCE.copy()
    reference[1200:1400] = 48.0
    make = lambda: {"x": IMCController(sandwich, a_f=0.355, n=2, form=form, reference=reference)}  # noqa: E731
    outcome, chunks = _assert_same(make, reference[:, None],
                                   preposition=lambda: PrePositioner([float(reference[0]) - 3.0], max_samples=3000))
    assert outcome.preposition_samples > 0
    command = _columns(chunks)["x.command"]
    assert np.any((command == 10.0) | (command == 0.0))  # clamped samples, back-calculated alike


def test_imc_tracks_and_the_fused_record_is_the_python_one_on_the_true_model():
    make = lambda: {"x": IMCController(_bouc_wen_model(), a_f=0.355, n=1, reference=REFERENCE)}  # noqa: E731
    _, chunks = _assert_same(make, REFERENCE[:, None], preposition=lambda: PrePositioner([float(REFERENCE[0]) - 3.0]))
    columns = _columns(chunks)
    assert np.max(np.abs(columns["x.reference"][-1500:] - columns["x.measured"][-1500:])) < 0.05


def test_two_axes_with_different_controllers_and_feedforward_pid():
    model = _bouc_wen_model()

    def make():
        return {"y": PID(kp=0.05, ki=0.02), "x": FeedforwardPID(model, kp=0.1, ki=0.01, reference=REFERENCE)}

    reference = np.column_stack([np.full(len(REFERENCE), 12.0), REFERENCE])
    _assert_same(make, reference, preposition=lambda: PrePositioner([11.0, float(REFERENCE[0]) - 2.0]),
                 include_internal=False)


def test_feedforward_pid_and_imc_on_a_preisach_sandwich_clamped_on_two_axes():
    # Ĥ⁻¹ stepped by its exact per-sample inverse, back-calculated at the clamped samples (the forward step), in both
    # loops; the Y axis runs X's model (a mismatched model: d_m and the PID's error are not zero).
    model = _preisach_model()
    reference = REFERENCE.copy()
    reference[1200:1400] = 48.0  # beyond the model's and the stage's stroke: both commands clamp

    def make():
        return {"x": FeedforwardPID(model, kp=0.05, ki=0.01, reference=reference),
                "y": IMCController(model, a_f=0.355, n=2, reference=reference)}

    start = float(reference[0]) - 3.0
    outcome, chunks = _assert_same(make, np.column_stack([reference, reference]),
                                   preposition=lambda: PrePositioner([start, start], max_samples=3000))
    columns = _columns(chunks)
    for axis in ("x", "y"):
        assert np.any(columns[f"{axis}.command"] == 10.0), axis


def test_a_non_finite_reference_is_a_controller_fault_alike_and_goes_safe():
    reference = np.full(3000, 20.0)
    reference[1700] = np.nan  # the PID refuses it at k = 1700 (the Controller protocol's faults)
    outcome, chunks = _assert_same(lambda: {"x": PID(kp=0.05, ki=0.02)}, reference[:, None])
    assert outcome.fault == "controller x: pid: the measurement or the reference is not finite: axis goes to its safe state"
    assert outcome.n_samples == 1700
    assert outcome.safe_ramp_samples > 0 and sum(len(c["x.command"]) for _, c in chunks) == 1700


def test_an_abort_stops_the_compiled_loop_between_blocks():
    executor = Executor(SimulatedStageDriver("xt-stage", seed=0))
    block = COMPILED_BLOCK_SAMPLES
    outcome = executor.run_colocated({"x": PID(kp=0.05, ki=0.02)}, np.full((5 * block, 1), 20.0), reset=True,
                                     chunk_samples=block, on_chunk=lambda columns, start: executor.abort("test"))
    assert outcome.aborted and outcome.n_samples == block
    assert outcome.safe_ramp_samples > 0 and executor.last_applied.tolist() == [0.0, 0.0]


def test_the_cc_actuator_runs_compiled_too():
    reference = np.full(2000, 8.0)[:, None]
    _assert_same(lambda: {"x": PID(kp=0.5, ki=0.05)}, reference, plant="cc-actuator",
                 preposition=lambda: PrePositioner([5.0], max_samples=1000))


def test_controllers_without_a_compiled_form_are_stepped_from_python():
    # The compound controller has no compiled form: both executors step it from Python, alike.
    reference = REFERENCE[:1500]
    linear_part = {"k_over_T": 2.0e5, "c_over_T": 12.6, "m_over_T": 0.02}  # cc-actuator's (PLANT.md)
    assert compiled_form(CompoundController(**linear_part, reference=reference)) is None
    _assert_same(lambda: {"x": CompoundController(**linear_part, reference=reference)}, reference[:, None], compiled=False,
                 plant="cc-actuator")


def _client_command(controller, y, r) -> float:
    """u(k) as a remote client sends it; where r is NaN, a NaN command (a faulty client: the stage must fault it —
    the project's controllers refuse a NaN reference themselves)."""
    return float(r) if r != r else controller.step(float(y[0]), float(r))


def _remote(compiled: bool, controller, reference):
    executor = Executor(SimulatedStageDriver("xt-stage", seed=0), compiled_loops=compiled)
    loop, y = executor.open_remote(["x"], watchdog_ms=60_000, reset=True)
    fault = None
    for r in reference:
        try:
            y = executor.step_remote(loop.token, {"x": _client_command(controller, y, r)})
        except Exception as error:  # the stage's fault, as the service would report it
            fault = str(error)
            break
    outcome, columns = executor.close_remote(loop.token)
    return executor, outcome, columns, fault


def test_the_remote_loop_step_is_bit_for_bit_compiled_or_not():
    # Limits beyond the rated range, a step beyond the stroke (clamped samples), then a NaN (fault).
    reference = np.concatenate([np.full(300, 20.0), np.full(300, 56.0), np.full(100, 30.0), [np.nan]])
    runs = [_remote(compiled, PID(kp=0.02, ki=0.02, u_min=-5.0, u_max=20.0), reference) for compiled in (True, False)]
    (ex_a, out_a, cols_a, fault_a), (ex_b, out_b, cols_b, fault_b) = runs
    assert out_a == out_b and fault_a == fault_b and "not finite" in fault_a
    assert out_a.saturated["x"] > 10 and out_a.n_samples == 700
    assert list(cols_a) == list(cols_b)
    for name in cols_a:
        assert cols_a[name].tobytes() == cols_b[name].tobytes(), name
    assert ex_a.guard.saturation_counts == ex_b.guard.saturation_counts
    assert ex_a.last_applied.tolist() == ex_b.last_applied.tolist() == [0.0, 0.0]  # ramped to safe state


@pytest.mark.parametrize("model", [_bouc_wen_model, _gpi_model, _preisach_model, _nn_model],
                         ids=["bouc_wen", "gpi", "preisach", "nn"])
def test_a_compiled_stepper_gives_the_controllers_commands(model):
    # The remote client steps controllers through their compiled form: hold, then the reference.
    from piezolab.control.compiled import CompiledStepper
    from piezolab.control.tracking import begin_hold, begin_reference
    from piezolab.plants import make_plant

    reference = REFERENCE[:1500].copy()
    reference[700:800] = 49.0  # clamped samples
    controllers = [IMCController(model(), a_f=0.355, n=1, reference=reference),
                   FeedforwardPID(model(), kp=0.05, ki=0.01, reference=reference)]
    for python in controllers:
        stepper = CompiledStepper.of(python)
        assert stepper is not None
        plant = make_plant("xt-stage")
        for c in (python, stepper):
            begin_hold(c)
        row = np.zeros((1, 2))
        for k in range(300 + len(reference)):
            holding = k < 300
            if k == 300:
                for c in (python, stepper):
                    begin_reference(c)
            y, r = float(plant.measure()[0]), 20.0 if holding else float(reference[k - 300])
            u = python.step(y, r)
            assert np.float64(stepper.step(y, r)).tobytes() == np.float64(u).tobytes(), (type(python).__name__, k)
            row[0, 0] = u
            plant.run(row)


def _remote_frames(controller, reference):
    """:func:`_remote` through the stage's hot path: each step frame to ``frame_step``, the general path where it declines."""
    from piezolab.control.compiled import STEP_CLAMPED, STEP_DECLINED, STEP_OK
    from services.bus import frames

    executor = Executor(SimulatedStageDriver("xt-stage", seed=0))
    loop, y = executor.open_remote(["x"], watchdog_ms=60_000, reset=True)
    template = frames.encode({"x.command": np.zeros(1)}, header={"loop": loop.token})
    prefix = template[:-8]
    row = executor.frame_stepper(loop.token, prefix)
    reply_template = frames.encode({"x.measured": np.zeros(1), "y.measured": np.zeros(1)}, header={"loop": loop.token})
    statuses = {STEP_OK: 0, STEP_CLAMPED: 0, STEP_DECLINED: 0}
    fault = None
    for r in reference:
        u = _client_command(controller, y, r)
        reply = bytearray(reply_template)
        status = row.frame_step(prefix + np.float64(u).tobytes(), reply)
        statuses[status] += 1
        if status == STEP_CLAMPED:
            executor.note_clamped(loop.token)
        if status != STEP_DECLINED:
            y = np.frombuffer(bytes(reply), dtype="<f8")[-2:]
            continue
        try:
            y = executor.step_remote(loop.token, {"x": u})
        except Exception as error:  # the stage's fault, as the service would report it
            fault = str(error)
            break
    outcome, columns = executor.close_remote(loop.token)
    return executor, outcome, columns, fault, statuses


def test_the_remote_hot_path_is_bit_for_bit_the_general_path():
    # Longer than the recorder's first buffer (4096) and the plant's noise block (8192): the hot
    # path declines when either is full and the general path makes room; clamped samples; a NaN.
    reference = np.concatenate([np.full(4000, 20.0), np.full(300, 56.0), np.full(6000, 30.0), [np.nan]])
    ex_a, out_a, cols_a, fault_a, statuses = _remote_frames(PID(kp=0.02, ki=0.02, u_min=-5.0, u_max=20.0), reference)
    ex_b, out_b, cols_b, fault_b = _remote(False, PID(kp=0.02, ki=0.02, u_min=-5.0, u_max=20.0), reference)
    assert out_a == out_b and fault_a == fault_b and "not finite" in fault_a
    assert out_a.n_samples == 10_300 and out_a.saturated["x"] > 10
    assert statuses[1] > 10 and 3 <= statuses[2] <= 10, statuses  # STEP_CLAMPED, STEP_DECLINED
    for name in cols_a:
        assert cols_a[name].tobytes() == cols_b[name].tobytes(), name
    assert ex_a.guard.saturation_counts == ex_b.guard.saturation_counts
    assert ex_a.last_applied.tolist() == ex_b.last_applied.tolist() == [0.0, 0.0]


def test_the_remote_hot_path_declines_once_the_loop_is_closed():
    from piezolab.control.compiled import STEP_DECLINED, STEP_OK
    from services.bus import frames

    executor = Executor(SimulatedStageDriver("xt-stage", seed=0))
    loop, _ = executor.open_remote(["x"], watchdog_ms=60_000, reset=True)
    prefix = frames.encode({"x.command": np.zeros(1)}, header={"loop": loop.token})[:-8]
    row = executor.frame_stepper(loop.token, prefix)
    reply = bytearray(frames.encode({"x.measured": np.zeros(1), "y.measured": np.zeros(1)}, header={"loop": loop.token}))
    assert row.frame_step(prefix + np.float64(1.0).tobytes(), reply) == STEP_OK
    assert row.frame_step(b"another frame" + bytes(3), reply) == STEP_DECLINED  # not this layout
    assert row.frame_step(prefix + np.float64(np.inf).tobytes(), reply) == STEP_DECLINED  # the general path faults it
    executor.abort("test")
    before = row.steps
    assert row.frame_step(prefix + np.float64(1.0).tobytes(), reply) == STEP_DECLINED
    assert row.steps == before and executor.frame_stepper(loop.token, prefix) is None
