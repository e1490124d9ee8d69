"""STOP / abort in the stage executor (issue 12): a co-located loop stops within 1 ms of stage time.

The evidence is the record itself: the rows the loop had done when the abort reached it
(``stop_requested_at``) against the rows it kept, never a wall-clock duration.
"""

import threading

import numpy as np

from piezolab.control import PID
from piezolab.control._compiled import LOOP_CHECKED
from piezolab.control.compiled import LOOP_STOPPED, STOP_CHECK_SAMPLES, CompiledLoop, compiled_form
from piezolab.plants import make_plant
from services.stage.driver import SimulatedStageDriver
from services.stage.executor import COMPILED_BLOCK_SAMPLES, Executor
from services.stage.leases import LeaseManager

N_LONG = 3_000_000  # ~100 s of stage time; stopped long before its end


def _executor():
    events = []
    executor = Executor(SimulatedStageDriver("xt-stage", seed=0), on_event=lambda e, d: events.append((e, d)))
    return executor, events


def _pid():
    return PID(kp=0.05, ki=0.02)


def _compiled_loop(n: int) -> CompiledLoop:
    plant = make_plant("xt-stage", seed=0)
    reference = np.full((n, 1), 5.0)
    return CompiledLoop(plant, [0], [compiled_form(_pid())], reference, input_range=(0.0, 10.0),
                        command=np.zeros(2), record_names=["x.reference", "x.command", "x.applied", "x.measured"])


def test_a_stop_requested_before_the_kernel_runs_records_nothing():
    loop = _compiled_loop(1000)
    assert loop.request_stop() == 0
    record = np.zeros((4, 1000))
    rows, status, _, _ = loop.run(record, 0, 1000)
    assert (rows, status) == (0, LOOP_STOPPED)


def test_the_kernel_sees_a_stop_set_by_another_thread_in_the_middle_of_one_block():
    loop = _compiled_loop(N_LONG)
    record = np.zeros((4, N_LONG))
    result = {}
    runner = threading.Thread(target=lambda: result.update(out=loop.run(record, 0, N_LONG)))
    runner.start()
    # The kernel publishes its row count at every check: wait until it is well inside the block.
    while loop.plan.progress[LOOP_CHECKED] < 10 * STOP_CHECK_SAMPLES:
        pass
    requested_at = loop.request_stop()
    runner.join()
    rows, status, _, _ = result["out"]
    assert status == LOOP_STOPPED
    # The kernel publishes a check's count, then reads the flag: a request between the two is
    # seen at that very check, so the loop may stop at the count the request returned.
    assert requested_at <= rows < N_LONG
    assert rows - requested_at <= STOP_CHECK_SAMPLES  # 1 ms of stage time at 30 kHz
    assert rows % STOP_CHECK_SAMPLES == 0


def test_an_abort_stops_a_compiled_colocated_loop_within_30_samples_and_keeps_every_row():
    executor, events = _executor()
    chunks = []
    aborted = threading.Event()

    def on_telemetry(columns, start):  # from the loop's publishing thread, while the kernel runs
        if not aborted.is_set() and start >= 3 * COMPILED_BLOCK_SAMPLES:
            aborted.set()
            executor.abort("test")

    executor._on_telemetry = on_telemetry
    outcome = executor.run_colocated({"x": _pid()}, np.full((N_LONG, 1), 5.0), chunk_samples=5000,
                                     on_chunk=lambda columns, start: chunks.append((start, columns)))
    assert outcome.aborted and outcome.fault is None
    assert outcome.stop_requested_at is not None
    assert outcome.stop_requested_at <= outcome.n_samples <= outcome.stop_requested_at + STOP_CHECK_SAMPLES
    assert outcome.n_samples < N_LONG
    assert outcome.safe_ramp_samples > 0 and ("safe_state", "loop aborted") in events
    kept = sum(len(columns["x.measured"]) for _, columns in chunks)
    assert kept == outcome.n_samples  # every recorded row handed out
    assert [start for start, _ in chunks] == list(range(0, outcome.n_samples, 5000))
    assert executor.state == "idle" and executor.last_applied.tolist() == [0.0, 0.0]


def test_stop_now_stops_the_loop_while_the_lock_is_held_and_the_abort_is_announced_once():
    """The owner's liveliness callback stops the kernel without the executor's lock (issue 12:
    the lock's holder can wait for the GIL for tens of ms); the abort that follows adds nothing."""
    executor, events = _executor()
    stopped = threading.Event()

    def on_telemetry(columns, start):
        if not stopped.is_set() and start >= 3 * COMPILED_BLOCK_SAMPLES:
            stopped.set()
            with executor._lock:  # someone holds the lock: stop_now must not need it
                assert executor.stop_now("the lease holder went away")

    executor._on_telemetry = on_telemetry
    outcome = executor.run_colocated({"x": _pid()}, np.full((N_LONG, 1), 5.0), chunk_samples=5000,
                                     on_chunk=lambda columns, start: None)
    assert outcome.aborted and outcome.n_samples < N_LONG
    assert outcome.stop_requested_at <= outcome.n_samples <= outcome.stop_requested_at + STOP_CHECK_SAMPLES
    assert executor.abort("the lease holder went away") is True  # it ran, and stop_now announced it
    names = [event for event, _ in events]
    assert names.count("aborted") == 1
    assert names.index("aborted") < names.index("safe_state")
    assert executor.state == "idle" and executor.last_applied.tolist() == [0.0, 0.0]
    assert executor.stop_now("idle") is False  # nothing runs: nothing to stop
    assert executor.abort("idle") is False  # and the next abort is its own again


def test_an_abort_stops_a_python_stepped_loop_at_the_next_sample():
    executor, _ = _executor()
    executor.compiled_loops = False
    chunks = []

    def abort_at_first_chunk(columns, start):
        chunks.append((start, columns))
        if len(chunks) == 1:
            executor.abort("test")

    outcome = executor.run_colocated({"x": _pid()}, np.full((20_000, 1), 5.0), chunk_samples=600,
                                     on_chunk=abort_at_first_chunk)
    assert outcome.aborted and outcome.n_samples == outcome.stop_requested_at == 600
    assert sum(len(c["x.measured"]) for _, c in chunks) == 600


def test_an_operation_whose_lease_was_aborted_before_it_began_begins_aborted():
    executor, events = _executor()
    leases = LeaseManager()
    lease = leases.acquire("control:test", 30.0)
    leases.abort_current()  # the abort came between acquire and loop/run
    outcome = executor.run_colocated({"x": _pid()}, np.full((N_LONG, 1), 5.0), on_chunk=lambda c, s: None,
                                     cancelled=lambda: lease.aborted)
    assert outcome.aborted and outcome.n_samples == 0 and outcome.stop_requested_at == 0
    # The next operation, under a fresh lease, runs in full (the aborted one released first: the
    # lease's token, not its owner's name, is the capability, so the same owner cannot re-take it).
    leases.release(lease.token)
    fresh = leases.acquire("control:test", 30.0)
    outcome = executor.run_colocated({"x": _pid()}, np.full((900, 1), 5.0), on_chunk=lambda c, s: None,
                                     cancelled=lambda: fresh.aborted)
    assert not outcome.aborted and outcome.n_samples == 900


def test_a_halt_ramps_an_idle_stage_that_holds_a_command_to_its_safe_state():
    executor, events = _executor()
    executor.run_colocated({"x": _pid()}, np.full((3000, 1), 5.0), on_chunk=lambda c, s: None)
    assert executor.state == "idle" and executor.last_applied[0] > 0.0  # a loop ends holding its last command
    assert executor.abort("plain abort") is False and executor.last_applied[0] > 0.0  # abort: nothing ran, nothing moves
    assert executor.halt("STOP") is False  # nothing ran ...
    assert executor.last_applied.tolist() == [0.0, 0.0] and ("safe_state", "STOP") in events  # ... but it went safe
    assert executor.state == "idle"
