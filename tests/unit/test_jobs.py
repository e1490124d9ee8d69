"""The job queue: FIFO one at a time within a lane, lanes in parallel, cancel of a queued job."""

import threading
import time

from services.jobs import TERMINAL, JobQueue


def _wait(queue, job_id, states=TERMINAL, timeout_s=30.0):
    deadline = time.monotonic() + timeout_s
    while queue.get(job_id).status not in states:
        assert time.monotonic() < deadline, f"{job_id} still {queue.get(job_id).status}"
        time.sleep(0.01)
    return queue.get(job_id)


def test_jobs_of_one_lane_run_one_at_a_time_in_order():
    release, order = threading.Event(), []

    def run(job, progress):
        order.append(job.spec["name"])
        if job.spec["name"] == "first":
            assert release.wait(30)
        return {}

    queue = JobQueue(run, lane=lambda spec: spec["stage"])
    try:
        first = queue.submit({"stage": "xt1", "name": "first"})
        second = queue.submit({"stage": "xt1", "name": "second"})
        _wait(queue, first.id, states=("running",))
        assert queue.get(second.id).status == "queued"  # behind the running job of its lane
        release.set()
        assert _wait(queue, second.id).status == "succeeded" and order == ["first", "second"]
    finally:
        queue.stop()


def test_lanes_run_in_parallel():
    both_running = threading.Barrier(2, timeout=30)  # breaks (and fails both jobs) if they ran in turn

    def run(job, progress):
        both_running.wait()
        return {"stage": job.spec["stage"]}

    queue = JobQueue(run, lane=lambda spec: spec["stage"])
    try:
        jobs = [queue.submit({"stage": stage}) for stage in ("xt1", "cc1")]
        assert [_wait(queue, job.id).status for job in jobs] == ["succeeded", "succeeded"]
    finally:
        queue.stop()


def test_a_queued_job_is_cancelled_without_running():
    release, ran = threading.Event(), []

    def run(job, progress):
        ran.append(job.id)
        assert release.wait(30)
        return {}

    queue = JobQueue(run)
    try:
        first, second = queue.submit({}), queue.submit({})
        _wait(queue, first.id, states=("running",))
        assert queue.cancel(second.id).status == "cancelled"
        release.set()
        assert _wait(queue, first.id).status == "succeeded" and ran == [first.id]
    finally:
        queue.stop()
