"""One action on a stack, run inside a network namespace by test_two_hosts.py; prints its outcome as JSON.

    python tests/service/bus_probe.py run URL SPEC      submit a run over REST and wait for its end
    python tests/service/bus_probe.py bus ROLE STAGE    look at the bus with this process's settings
                                                        (PIEZOLAB_* variables) as ROLE

The bus probe reports what such a process can reach: the stages it lists, the stage's
``info`` (or the error), and whether the control service answers a job submission (a short run on that stage).
"""

from __future__ import annotations

import json
import sys
import time
import urllib.error
import urllib.request


def run(url: str, spec: str) -> dict:
    request = urllib.request.Request(f"{url}/api/runs", data=spec.encode(), method="POST",
                                     headers={"Content-Type": "application/json"})
    try:
        with urllib.request.urlopen(request, timeout=30) as reply:
            run_id = json.loads(reply.read())["id"]
    except urllib.error.HTTPError as error:
        return {"status": "refused", "code": error.code, "body": error.read().decode(errors="replace")}
    deadline = time.monotonic() + 180
    while time.monotonic() < deadline:
        with urllib.request.urlopen(f"{url}/api/runs/{run_id}", timeout=30) as reply:
            state = json.loads(reply.read())
        if state["status"] in ("succeeded", "failed", "aborted", "interrupted"):
            return state
        time.sleep(0.2)
    return {"status": "timeout", "id": run_id}


def bus(role: str, stage_id: str) -> dict:
    from services.bus.config import open_session
    from services.bus.rpc import RemoteError, call
    from services.stage.client import StageClient, list_stages
    from stack.settings import Settings

    settings = Settings()
    try:
        session = open_session(settings, listen=False, role=role)
    except Exception as error:  # a client that cannot open any link is refused at open
        return {"links": 0, "stages": [], "control_answered": False, "open_error": f"{type(error).__name__}: {error}"}
    try:
        time.sleep(1.5)  # a session with the credentials has its link by now
        outcome: dict = {"stages": list_stages(session, timeout_s=1.0), "links": len(list(session.info.routers_zid()))}
        try:
            outcome["info"] = StageClient(session, stage_id, timeout_s=2.0).info().id
        except Exception as error:  # what went wrong is the finding
            outcome["info_error"] = f"{type(error).__name__}: {error}"
        job = {"stage": stage_id, "placement": "colocated",
               "axes": {"x": {"controller": {"type": "pid", "kp": 0.02, "ki": 0.02},
                              "reference": {"type": "xt_reference", "params": {"n_samples": 3_000}}}}}
        try:  # a job submission, as only the backend may send it
            outcome["control_job"] = call(session, f"piezolab/control/{settings.control_id}/runs/submit", job,
                                          timeout_s=2.0).get("job")
            outcome["control_answered"] = True
        except RemoteError as error:
            outcome["control_answered"] = False
            outcome["control_error"] = str(error)
        return outcome
    finally:
        session.close()


if __name__ == "__main__":
    action = sys.argv[1]
    result = run(sys.argv[2], sys.argv[3]) if action == "run" else bus(sys.argv[2], sys.argv[3])
    print(json.dumps(result), flush=True)
