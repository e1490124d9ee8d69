"""``piezolab bench loop``: closed-loop samples per second of the sandwich IMC on ``xt-stage`` X.

Fields (a contract): ``colocated_samples_per_s`` (controller and plant in the stage
process, ``loop/run``, timed from this process: request, loop, telemetry and reply),
``remote_samples_per_s`` (lockstep, one Zenoh message per sample from this process), and,
in the same run, ``transport_roundtrips_per_s``: a bare one-message ping-pong between this
process and a second one with the same bus settings — the ceiling for the remote
placement. The three are measured in ``ROUNDS`` alternating rounds and each is the best
of its rounds (``rounds`` lists them all): the machine is shared, and alternating keeps
the remote loop and its ceiling under the same load. Targets (issue 4): colocated
≥ 300 000, remote ≥ 0.8 × transport.
"""

from __future__ import annotations

import subprocess
import sys
import time
from contextlib import contextmanager

import numpy as np
import zenoh

from benchmarks.ident import make_records
from benchmarks.tracking import identify_models
from piezolab.control.imc import IMCController
from piezolab.signals import design
from services.bus.config import open_session
from services.stage.client import StageClient, list_stages, run_remote_loop
from stack.launch import free_port, settings_env, stage_process
from stack.settings import Settings

FS = 30000.0
COLOCATED_SAMPLES = 30_000
REMOTE_SAMPLES = 3_000
PINGS = 3_000
ROUNDS = 5  # each figure is the best of this many rounds (the machine is shared: single rounds range ±40 %)
TARGETS = {"colocated_samples_per_s": 300_000, "remote_over_transport": 0.8}

# The second process of the ping-pong: a queryable that answers every query with its payload.
# It serves as the stage role under piezolab/stage/**, the querier asks as a tool: the bus's
# access rules (services/bus/access.py) drop a queryable or a query anywhere else, and the
# ceiling must cross the same rules as the loop's own steps.
ECHO_KEY = "piezolab/stage/bench-echo"
_ECHO = f"""
import sys
ECHO_KEY = {ECHO_KEY!r}
from services.bus.config import open_session
from stack.settings import load_settings
session = open_session(load_settings(), role="stage")
q = session.declare_queryable(ECHO_KEY, lambda query: query.reply(ECHO_KEY, query.payload))
print("echo ready", flush=True)
sys.stdin.read()  # until the benchmark closes our stdin
q.undeclare()
session.close()
"""


@contextmanager
def _echo_querier(settings: Settings):
    """A querier on the echo queryable of a second process with ``settings``' bus (the ping-pong's two ends)."""
    process = subprocess.Popen([sys.executable, "-c", _ECHO], env=settings_env(settings), stdin=subprocess.PIPE,
                               stdout=subprocess.PIPE, text=True)
    try:
        assert process.stdout.readline().strip() == "echo ready"
        session = open_session(settings, listen=False)
        try:
            # Received as RemoteLoop receives a step (no consolidation, the first reply), so that
            # the ceiling and the loop differ only in what a step does at both ends.
            querier = session.declare_querier(ECHO_KEY, consolidation=zenoh.ConsolidationMode.NONE)
            payload = np.zeros(2).tobytes()
            deadline = time.monotonic() + 10
            while not list(querier.get(payload=payload)):  # wait until the peers have met
                assert time.monotonic() < deadline, "echo process never answered"
            for _ in range(200):
                querier.get(payload=payload).recv()
            yield querier
        finally:
            session.close()
    finally:
        process.stdin.close()
        try:
            process.wait(timeout=10)
        except subprocess.TimeoutExpired:
            process.kill()
            process.wait()


def _transport_roundtrips(querier) -> float:
    payload = np.zeros(2).tobytes()
    start = time.perf_counter()
    for _ in range(PINGS):
        querier.get(payload=payload).recv()
    return PINGS / (time.perf_counter() - start)


def run(settings: Settings) -> dict:
    model = identify_models(make_records(settings.seed), hammerstein=False)["sandwich"]
    reference = design("xt_reference", {"n_samples": COLOCATED_SAMPLES}, FS).samples
    controller = IMCController(model, a_f=0.355, n=1, reference=reference).to_json()
    short = reference[:REMOTE_SAMPLES]
    short_controller = IMCController(model, a_f=0.355, n=1, reference=short).to_json()
    bench_settings = settings.model_copy(update={"zenoh_port": free_port(), "zenoh_mode": "peer", "stage_id": "loop"})
    echo_settings = bench_settings.model_copy(update={"zenoh_port": free_port()})
    rounds: dict[str, list[float]] = {"colocated": [], "remote": [], "transport": []}
    with stage_process(bench_settings), _echo_querier(echo_settings) as echo:
        session = open_session(bench_settings, listen=False)
        try:
            deadline = time.monotonic() + 20
            while "loop" not in list_stages(session, timeout_s=0.5):
                assert time.monotonic() < deadline, "stage never appeared"
            stage = StageClient(session, "loop")
            stage.run_colocated({"x": short_controller}, {"x": short}, reset=True)  # warm-up (JIT, links)
            run_remote_loop(stage, {"x": short_controller}, {"x": short[:300]}, reset=True, watchdog_ms=5_000)
            # The machine is shared: the rounds alternate, so that the remote loop and its ceiling
            # see the same load, and each figure is the best of its rounds.
            for _ in range(ROUNDS):
                start = time.perf_counter()
                colocated = stage.run_colocated({"x": controller}, {"x": reference}, reset=True)
                rounds["colocated"].append(colocated.summary.n_samples / (time.perf_counter() - start))
                start = time.perf_counter()
                remote = run_remote_loop(stage, {"x": short_controller}, {"x": short}, reset=True,
                                         watchdog_ms=5_000)
                rounds["remote"].append(remote.summary.n_samples / (time.perf_counter() - start))
                rounds["transport"].append(_transport_roundtrips(echo))
        finally:
            session.close()
    colocated_rate, remote_rate, transport = (max(rounds[name]) for name in ("colocated", "remote", "transport"))
    return {
        "colocated_samples_per_s": round(colocated_rate),
        "remote_samples_per_s": round(remote_rate),
        "transport_roundtrips_per_s": round(transport),
        "remote_over_transport": round(remote_rate / transport, 3),
        "rounds": {**{name: [round(value) for value in values] for name, values in rounds.items()},
                   "remote_over_transport": [round(r / t, 3) for r, t in zip(rounds["remote"], rounds["transport"])]},
        "samples": {"colocated": COLOCATED_SAMPLES, "remote": REMOTE_SAMPLES, "pings": PINGS, "rounds": ROUNDS},
        "controller": "sandwich IMC (a_F 0.355, n 1, two-DOF, preview 2), model from bench ident's procedure",
        "targets": TARGETS,
    }


def table(result: dict) -> str:
    return "\n".join([
        f"colocated_samples_per_s     {result['colocated_samples_per_s']:>10,}   target ≥ {TARGETS['colocated_samples_per_s']:,}",
        f"remote_samples_per_s        {result['remote_samples_per_s']:>10,}",
        f"transport_roundtrips_per_s  {result['transport_roundtrips_per_s']:>10,}   "
        f"remote/transport {result['remote_over_transport']:.3f} (target ≥ {TARGETS['remote_over_transport']})",
    ])
