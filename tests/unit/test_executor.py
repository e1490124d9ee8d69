"""The stage executor with the real simulated driver, in one process (no bus).

The bus-level behaviour is in tests/conformance; this pins the safety rules themselves.
"""

import time

import numpy as np
import pytest

from piezolab.control import PID
from services.stage.driver import SimulatedStageDriver
from services.stage.executor import Busy, Executor
from services.stage.leases import BadLease, LeaseManager, StageBusy


def _executor(**kwargs):
    events = []
    executor = Executor(SimulatedStageDriver("xt-stage", seed=0), on_event=lambda e, d: events.append((e, d)), **kwargs)
    return executor, events


def _playback(executor, commands, **kwargs):
    chunks = []
    outcome = executor.playback(commands, on_chunk=lambda columns, start: chunks.append((start, columns)), **kwargs)
    return outcome, chunks


def test_out_of_range_commands_are_clamped_and_counted():
    executor, _ = _executor()
    u = np.column_stack([np.linspace(-2, 12, 1000), np.full(1000, 5.0)])
    outcome, chunks = _playback(executor, u, chunk_samples=300)
    applied = np.concatenate([c["x.applied"] for _, c in chunks])
    assert applied.min() >= 0.0 and applied.max() <= 10.0
    assert outcome.saturated == {"x": int(((u[:, 0] < 0) | (u[:, 0] > 10)).sum()), "y": 0}
    assert [start for start, _ in chunks] == [0, 300, 600, 900]
    assert np.concatenate([c["x.command"] for _, c in chunks]).tolist() == u[:, 0].tolist()


def test_a_nan_command_faults_before_anything_moves_and_ramps_to_safe_state():
    executor, events = _executor()
    _playback(executor, np.full((300, 2), 6.0))
    before = executor.driver.plant.true_state()
    u = np.full((500, 2), 6.0)
    u[250, 1] = np.nan
    outcome, chunks = _playback(executor, u)
    assert chunks == [] and outcome.n_samples == 0
    assert "y[250]" in outcome.fault and "not finite" in outcome.fault
    assert executor.state == "fault"
    assert executor.last_applied.tolist() == [0.0, 0.0]
    assert outcome.safe_ramp_samples == 180  # 6 V at 1 V/ms, 30 samples per ms
    assert ("safe_state", outcome.fault) in events
    assert before != executor.driver.plant.true_state()  # only the ramp moved it


def test_busy_while_running():
    executor, _ = _executor()

    def reenter(columns, start):
        with pytest.raises(Busy, match="playback"):
            executor.playback(np.zeros((2, 2)), on_chunk=lambda *a: None)

    executor.playback(np.zeros((10, 2)), on_chunk=reenter)
    assert executor.state == "idle"


def test_abort_stops_a_playback_between_chunks_and_goes_safe():
    executor, _ = _executor()

    def abort_after_first(columns, start):
        executor.abort("test")

    outcome = executor.playback(np.full((10_000, 2), 3.0), chunk_samples=1000, on_chunk=abort_after_first)
    assert outcome.aborted and outcome.n_samples == 1000
    assert outcome.safe_ramp_samples == 90
    assert executor.last_applied.tolist() == [0.0, 0.0]


def test_remote_loop_watchdog_goes_safe_when_commands_stop():
    executor, events = _executor()
    loop, y0 = executor.open_remote(["x"], watchdog_ms=20, reset=True)
    for _ in range(5):
        executor.step_remote(loop.token, {"x": 4.0})
    deadline = time.monotonic() + 5
    while executor.state == "running" and time.monotonic() < deadline:
        executor.check_watchdog()
        time.sleep(0.005)
    assert executor.state == "fault" and "watchdog" in executor.fault
    assert executor.last_applied[0] == 0.0
    assert any(event == "watchdog" for event, _ in events)
    outcome, columns = executor.close_remote(loop.token)
    assert outcome.n_samples == 5 and outcome.safe_ramp_samples == 120
    assert columns["x.command"].tolist() == [4.0] * 5


def test_colocated_and_remote_paths_give_the_same_trajectory():
    reference = np.full(400, 15.0)
    a, _ = _executor()
    chunks = []
    a.run_colocated({"x": PID(kp=0.05, ki=0.02)}, reference[:, None], reset=True,
                    on_chunk=lambda columns, start: chunks.append(columns))
    b, _ = _executor()
    loop, y = b.open_remote(["x"], watchdog_ms=60_000, reset=True)
    pid = PID(kp=0.05, ki=0.02)
    for r in reference:
        y = b.step_remote(loop.token, {"x": pid.step(float(y[0]), float(r))})
    _, columns = b.close_remote(loop.token)
    for name, values in columns.items():
        assert chunks[0][name].tobytes() == values.tobytes(), name


def test_leases_are_exclusive_and_expire():
    now = [0.0]
    leases = LeaseManager(clock=lambda: now[0])
    lease = leases.acquire("alice", ttl_s=10)
    with pytest.raises(StageBusy, match="alice"):
        leases.acquire("bob", ttl_s=10)
    with pytest.raises(StageBusy, match="alice"):
        leases.enter(None, "playback")
    with pytest.raises(BadLease):
        leases.enter("not-the-token", "playback")
    assert leases.enter(lease.token, "playback") is lease
    now[0] = 11.0
    assert leases.owner is None  # expired
    bob = leases.acquire("bob", ttl_s=10)
    leases.release(bob.token)
    assert leases.owner is None
