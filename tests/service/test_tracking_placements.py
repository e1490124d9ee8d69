"""A tracking run with pre-positioning gives the same trajectory in both placements."""

import time

import numpy as np
import pytest

from piezolab.signals import design
from services.bus.config import open_session
from services.stage.client import StageClient, list_stages, run_remote_loop
from stack.launch import free_port, stage_process
from stack.settings import Settings


@pytest.fixture(scope="module")
def stage(tmp_path_factory):
    settings = Settings(zenoh_port=free_port(), stage_id="trk", data_dir=tmp_path_factory.mktemp("var"))  # its bus secret
    with stage_process(settings):
        session = open_session(settings, listen=False)
        deadline = time.monotonic() + 20
        while "trk" not in list_stages(session, timeout_s=0.5):
            assert time.monotonic() < deadline, "stage never appeared"
        yield StageClient(session, "trk")
        session.close()


def test_preposition_then_reference_bit_for_bit_in_both_placements(stage):
    reference = design("xt_reference", {"n_samples": 600}, 30000.0).samples
    target = float(reference[0]) - 3.0  # PLANT.md: r(0) − offset, offset 3 µm
    controller = {"type": "pid", "kp": 0.02, "ki": 0.02, "kd": 0.0}
    kwargs = dict(reset=True, preposition={"x": target}, preposition_max_samples=20_000)
    colocated = stage.run_colocated({"x": controller}, {"x": reference}, **kwargs)
    remote = run_remote_loop(stage, {"x": controller}, {"x": reference}, watchdog_ms=5_000, **kwargs)
    n_pre = colocated.summary.preposition_samples
    assert n_pre > 30 and remote.summary.preposition_samples == n_pre
    assert colocated.summary.preposition_state == remote.summary.preposition_state == "settled"
    assert colocated.summary.n_samples == n_pre + len(reference) == remote.summary.n_samples
    for name in ("x.reference", "x.command", "x.applied", "x.measured", "x.position"):
        assert colocated.columns[name].tobytes() == remote.columns[name].tobytes(), name
    ref_column = colocated.columns["x.reference"]
    assert np.all(ref_column[:n_pre] == target)
    assert ref_column[n_pre:].tobytes() == reference.tobytes()
    # Settled: the 30 measurements up to and including k = 0's are inside ±10 nm of the set-point.
    assert np.all(np.abs(colocated.columns["x.measured"][n_pre - 29:n_pre + 1] - target) <= 0.01)
    assert abs(colocated.columns["x.measured"][n_pre - 30] - target) > 0.01


def test_a_preposition_that_never_settles_times_out_and_says_so(stage):
    reference = np.full(100, 20.0)
    controller = {"type": "pid", "kp": 0.0, "ki": 0.0}
    kwargs = dict(reset=True, preposition={"x": 20.0}, preposition_max_samples=300)
    colocated = stage.run_colocated({"x": controller}, {"x": reference}, **kwargs)
    remote = run_remote_loop(stage, {"x": controller}, {"x": reference}, watchdog_ms=5_000, **kwargs)
    for recording in (colocated, remote):
        assert recording.summary.preposition_state == "timeout"
        assert recording.summary.preposition_samples == 300
        assert recording.summary.n_samples == 300 + len(reference)


def test_the_sandwich_imc_with_preview_is_the_same_in_both_placements(stage):
    from piezolab.control.imc import IMCController
    from piezolab.models import LTIModel, SandwichModel
    from piezolab.models.hysteresis_models import BoucWenHysteresis
    from piezolab.plants.xt_stage import XT_AXES

    a = XT_AXES["x"]
    h = BoucWenHysteresis(a.d, a.alpha, a.beta, a.gamma)
    model = SandwichModel(LTIModel((0.0, a.b1), (1.0, -a.a1, -a.a2)), h,
                          LTIModel((0.0, a.e1, a.e2), (1.0, -a.c1, -a.c2)), h.inverse())
    reference = design("xt_reference", {"n_samples": 1500}, 30000.0).samples
    controller = IMCController(model, a_f=0.355, n=1, reference=reference).to_json()
    kwargs = dict(reset=True, preposition={"x": float(reference[0]) - 3.0})
    colocated = stage.run_colocated({"x": controller}, {"x": reference}, **kwargs)
    remote = run_remote_loop(stage, {"x": controller}, {"x": reference}, watchdog_ms=5_000, **kwargs)
    assert colocated.summary.preposition_state == "settled"
    for name in ("x.reference", "x.command", "x.applied", "x.measured"):
        assert colocated.columns[name].tobytes() == remote.columns[name].tobytes(), name
    start = colocated.summary.preposition_samples
    error = colocated.columns["x.reference"][start + 300:] - colocated.columns["x.measured"][start + 300:]
    assert np.max(np.abs(error)) < 0.05  # tracks on the stage, through the executor, with preview


def test_the_remote_loop_hands_out_its_rows_while_it_runs(stage):
    reference = design("xt_reference", {"n_samples": 2500}, 30000.0).samples
    controller = {"type": "pid", "kp": 0.02, "ki": 0.02, "kd": 0.0}
    chunks = []
    remote = run_remote_loop(stage, {"x": controller}, {"x": reference}, watchdog_ms=5_000, reset=True,
                             preposition={"x": float(reference[0]) - 3.0}, on_chunk=lambda c, s: chunks.append((s, c)))
    n = remote.summary.n_samples
    assert [start for start, _ in chunks] == list(range(0, n, 1000))  # every 1000 rows, then the rest
    assert all(len(c["x.command"]) == 1000 for _, c in chunks[:-1])
    for name in ("x.command", "x.measured", "x.reference"):
        handed = np.concatenate([c[name] for _, c in chunks])
        assert handed.tobytes() == remote.columns[name].tobytes(), name


def test_an_xy_loop_with_a_python_stepped_controller_is_the_same_in_both_placements(stage):
    # The compound controller has no compiled form: the remote client steps both axes from
    # Python (the PID on x through its compiled stepper), the stage's hot path still applies them.
    from piezolab.control.compound import CompoundController

    reference = design("xt_reference", {"n_samples": 1200}, 30000.0).samples
    controllers = {"x": {"type": "pid", "kp": 0.02, "ki": 0.02, "kd": 0.0},
                   "y": CompoundController(k_over_T=2.0e5, c_over_T=12.6, m_over_T=0.02,  # cc-actuator's linear part
                                           reference=reference).to_json()}
    references = {"x": reference, "y": reference - 5.0}
    kwargs = dict(reset=True, preposition={"x": float(reference[0]) - 3.0, "y": float(reference[0]) - 8.0})
    colocated = stage.run_colocated(controllers, references, **kwargs)
    remote = run_remote_loop(stage, controllers, references, watchdog_ms=5_000, **kwargs)
    assert colocated.summary.preposition_samples == remote.summary.preposition_samples > 0
    assert colocated.summary.n_samples == remote.summary.n_samples
    for axis in ("x", "y"):
        for signal in ("reference", "command", "applied", "measured"):
            name = f"{axis}.{signal}"
            assert colocated.columns[name].tobytes() == remote.columns[name].tobytes(), name


def test_an_xy_loop_of_compiled_controllers_is_the_same_in_both_placements(stage):
    reference = design("xt_reference", {"n_samples": 1200}, 30000.0).samples
    controllers = {"x": {"type": "pid", "kp": 0.02, "ki": 0.02, "kd": 0.0},
                   "y": {"type": "pid", "kp": 0.03, "ki": 0.01, "kd": 0.0}}
    references = {"x": reference, "y": reference[::-1].copy()}
    kwargs = dict(reset=True, preposition={"x": float(reference[0]) - 3.0, "y": float(reference[-1]) + 2.0})
    colocated = stage.run_colocated(controllers, references, **kwargs)
    remote = run_remote_loop(stage, controllers, references, watchdog_ms=5_000, **kwargs)
    assert colocated.summary == remote.summary
    for name in colocated.columns:
        if name in remote.columns:
            assert colocated.columns[name].tobytes() == remote.columns[name].tobytes(), name


@pytest.mark.parametrize("mix", ["compiled", "python"])
def test_a_non_finite_reference_is_a_controller_fault_that_sends_the_stage_safe(stage, mix):
    # The client's PID refuses the NaN (the Controller protocol's faults): the client aborts the loop, the stage
    # ramps to its safe state (0 V), the fault is raised. A client that only closed the loop would leave the stage
    # holding the PID's last command. "python": a compound controller on y, so the client steps both axes from
    # Python (LoopRows). (A NaN command sent to the stage: tests/conformance.)
    from piezolab.control.compound import CompoundController

    controllers = {"x": {"type": "pid", "kp": 0.02, "ki": 0.02, "kd": 0.0}}
    reference = np.concatenate([np.full(50, 20.0), [np.nan], np.full(10, 20.0)])
    references = {"x": reference}
    if mix == "python":
        controllers["y"] = CompoundController(k_over_T=2.0e5, c_over_T=12.6, m_over_T=0.02).to_json()
        references["y"] = np.full(len(reference), 20.0)
    with pytest.raises(FloatingPointError, match="pid: the measurement or the reference is not finite"):
        run_remote_loop(stage, controllers, references, watchdog_ms=5_000, reset=True)
    status = stage.status()
    assert status.state == "idle"
    assert all(value == 0.0 for value in status.last_applied.values()), status.last_applied  # the safe ramp ran
    record = stage.last_record()
    assert record.header["n_samples"] == 50 and not record.header["running"]
    assert np.max(record.columns["x.applied"]) > 1.0  # it was holding a command when the fault came
