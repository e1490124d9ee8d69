"""``make reproduce``: the papers' three batches on a fresh stack, three reports.

Starts its own stack on free loopback ports (``piezolab up``: stage ``xt1`` on xt-stage,
the ident and control services, the backend, and the extra stage ``cc1`` on cc-actuator
that the compound batch needs: setting ``extra_stages``), runs ``xt2013-identification``, ``xt2013-tracking`` and
``cc2020-compound`` through :func:`experiments.batch.run_batch_file`, writes
``<report-dir>/<batch>/`` for each, and stops what it started. A fresh data directory per
invocation (``var/reproduce/<UTC time>``) keeps the run logs the reports came from.

    python -m experiments.reproduce [--report-dir var/reports] [--data-dir DIR] [--only NAME ...]
"""

from __future__ import annotations

import argparse
import json
import sys
import time
import urllib.error
import urllib.request
from datetime import datetime, timezone
from pathlib import Path

from experiments import PAPER_BATCHES, spec_path
from experiments.batch import run_batch_file
from stack.launch import free_port, start_service, stop_process
from stack.settings import Settings

CC_STAGE_ID = "cc1"
STAGE_WAIT_S = 30.0


def wait_for_stage(url: str, stage_id: str, timeout_s: float = STAGE_WAIT_S) -> None:
    """Until the backend lists ``stage_id`` as online (it learns of stages over the bus)."""
    deadline = time.monotonic() + timeout_s
    while True:
        try:
            with urllib.request.urlopen(f"{url}/api/stages/{stage_id}", timeout=5) as response:
                if json.loads(response.read()).get("online"):
                    return
        except (urllib.error.URLError, ValueError):
            pass
        if time.monotonic() > deadline:
            raise RuntimeError(f"the backend at {url} did not see stage {stage_id!r} within {timeout_s:g} s")
        time.sleep(0.5)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m experiments.reproduce", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--report-dir", default="var/reports", help="reports go to REPORT_DIR/<batch name>/")
    parser.add_argument("--data-dir", default=None, help="the stack's data directory (default: a new "
                                                         "var/reproduce/<UTC time>)")
    parser.add_argument("--only", nargs="+", choices=PAPER_BATCHES, default=list(PAPER_BATCHES),
                        help="run only these batches")
    args = parser.parse_args(argv)
    stamp = datetime.now(timezone.utc).strftime("%Y%m%dT%H%M%SZ")
    data_dir = Path(args.data_dir or Path("var") / "reproduce" / stamp)
    settings = Settings(data_dir=data_dir, zenoh_port=free_port(), http_port=free_port(), viser_port=free_port(),
                        extra_stages=[f"{CC_STAGE_ID}:cc-actuator"])
    url = f"http://127.0.0.1:{settings.http_port}"
    print(f"reproduce: starting a stack at {url} (data in {data_dir})", flush=True)
    stack = start_service("up", settings, ready_line="piezolab is up", timeout_s=180)
    statuses = {}
    try:
        if "cc2020-compound" in args.only:  # `piezolab up` starts cc1 (setting extra_stages)
            wait_for_stage(url, CC_STAGE_ID)
        for name in args.only:
            print(f"\n=== {name} ===", flush=True)
            statuses[name] = run_batch_file(spec_path(name), url=url, report_dir=args.report_dir)
    finally:
        stop_process(stack, timeout_s=30)
    print("\nreproduce: " + ", ".join(f"{name} {'ok' if code == 0 else 'FAILED'}" for name, code in statuses.items()))
    return 0 if statuses and all(code == 0 for code in statuses.values()) else 1


if __name__ == "__main__":
    sys.exit(main())
