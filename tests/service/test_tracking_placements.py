"""A tracking run with pre-positioning gives the same trajectory in both placements."""

import time

import numpy as np
import pytest

from piezolab.control import PID
from piezolab.signals import design
from services.bus.config import open_session
from services.launch import free_port, stage_process
from services.settings import Settings
from services.stage.client import StageClient, list_stages, run_remote_loop


@pytest.fixture(scope="module")
def stage():
    settings = Settings(zenoh_port=free_port(), stage_id="trk")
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
    assert colocated.summary.n_samples == n_pre + len(reference) == remote.summary.n_samples
    for name in ("x.reference", "x.command", "x.applied", "x.measured", "x.position"):
        assert colocated.columns[name].tobytes() == remote.columns[name].tobytes(), name
    ref_column = colocated.columns["x.reference"]
    assert np.all(ref_column[:n_pre] == target)
    assert ref_column[n_pre:].tobytes() == reference.tobytes()
    # Settled: the last millisecond before k = 0 is inside ±10 nm of the set-point.
    assert np.all(np.abs(colocated.columns["x.measured"][n_pre - 30:n_pre] - target) <= 0.01)


def test_a_preposition_that_never_settles_is_a_fault(stage):
    reference = np.full(100, 20.0)
    recording = stage.run_colocated({"x": {"type": "pid", "kp": 0.0, "ki": 0.0}}, {"x": reference}, reset=True,
                                    preposition={"x": 20.0}, preposition_max_samples=300)
    assert recording.summary.fault and "pre-positioning" in recording.summary.fault
    stage.abort()  # clears the latched fault for the next test
