"""The fault suite (issue 12): a child of ``piezolab up`` killed at a random moment of a run, per placement.

The cases are ``bench faults``' own (benchmarks/faults.py ``_case``: a real stack, the
child killed by its PID with SIGKILL or SIGTERM at a seeded random point after the run has
started recording), here with assertions instead of a table: the run ends with the true
reason, the stage is safe and free, the log holds every sample the stage kept, and a new
run succeeds afterwards without anyone restarting anything. Each wait is bounded.
"""

from __future__ import annotations

import random
import signal

import pytest

from benchmarks import faults
from stack.launch import free_port
from stack.settings import Settings

pytestmark = pytest.mark.service


@pytest.fixture(scope="module")
def stack(tmp_path_factory):
    settings = Settings(data_dir=tmp_path_factory.mktemp("var"), zenoh_port=free_port(), http_port=free_port(),
                        viser_port=free_port(), extra_stages=[])
    stack = faults._Stack(settings)
    try:
        yield stack
    finally:
        stack.close()


@pytest.mark.parametrize("kill, placement, sig, status, reason", [
    ("control", "remote", signal.SIGTERM, "failed", "the control service 'control1' went away"),
    ("stage", "colocated", signal.SIGKILL, "failed", "stage 'xt1' went away"),
    ("stage", "colocated", signal.SIGTERM, "failed", "stage 'xt1' went away"),
    ("backend", "colocated", signal.SIGKILL, "interrupted", "the backend stopped"),
    # Stopped, not killed: it leaves the log's fill-in to its successor, which must complete it.
    ("backend", "colocated", signal.SIGTERM, "interrupted", "the backend stopped"),
])
def test_a_killed_child_ends_its_run_truthfully_and_loses_no_sample_the_stage_kept(stack, kill, placement, sig,
                                                                                   status, reason):
    case = faults._case(stack, kill, placement, sig, random.Random(f"{kill}{placement}{sig.name}"))
    assert case["run_status"] == status and reason in case["reason"], case
    assert case["next_run_s"] is not None, case  # a new run succeeded afterwards
    if kill == "stage":
        assert case["samples_logged"] > 0, case  # what was relayed before the stage died is kept
        # A stage stopped gracefully sends its last rows before it goes, and the run waits for
        # them. (A killed one can die with a chunk still in its send queue: not asserted, bench
        # faults counts it.)
        if sig == signal.SIGTERM:
            assert case["samples_logged"] >= case["samples_recorded"], case
        return
    assert case["samples_recorded"] > 0 and case["samples_logged"] == case["samples_recorded"], case
    if kill == "control":
        assert case["stage_safe_ms"] is not None, case  # the stage went safe once its controller's token went
