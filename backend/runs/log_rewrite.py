"""Write a torn run log anew from a stored record, in a process of its own.

Used by the recovery after a backend restart (recovery.py). Writing a long record is
seconds of Python holding the GIL (the run log writes ~240,000-300,000 rows/s on this
machine): done in the restarted backend's process, it slowed the requests of the runs that
came next (bench faults' backend-SIGTERM case: the next run 2.0-2.5 s after the signal with
the writing in-process, 1.1-1.4 s with no writing, 1.4-1.6 s with it in a child). A child
process runs on the other core instead; the backend's thread only waits for it.

``python -m backend.runs.log_rewrite LOG RUN_JSON COLUMNS_NPZ``: the log to replace, the run
(its id, spec and reason) as JSON, and every column of the stored record (``np.savez``,
names with ``.`` written as ``__``).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np

from runlog.mcap_log import PER_SAMPLE_LIMIT, RunLog
from runlog.read import RunLogError, read_run, recover


def rewrite_in_own_process(path: Path, run: dict[str, Any], columns: dict[str, np.ndarray]) -> None:
    """:func:`rewrite_log` in a child process; raises if it failed (with what it printed)."""
    spool = path.with_suffix(".mcap.record.npz")
    run_file = path.with_suffix(".mcap.run.json")
    try:
        np.savez(spool, **{name.replace(".", "__"): np.asarray(values) for name, values in columns.items()})
        run_file.write_text(json.dumps({key: run.get(key) for key in ("id", "spec", "reason")}))
        done = subprocess.run([sys.executable, "-m", "backend.runs.log_rewrite", str(path), str(run_file), str(spool)],
                              capture_output=True, text=True, cwd=Path(__file__).resolve().parents[2])
        if done.returncode != 0:
            raise RuntimeError(f"rewriting {path} failed ({done.returncode}): {done.stderr.strip()[-2000:]}")
    finally:
        spool.unlink(missing_ok=True)
        run_file.unlink(missing_ok=True)


def rewrite_log(path: Path, run: dict[str, Any], columns: dict) -> None:
    """Write ``path`` anew with the run's recovered events and every sample of ``columns``; replace it atomically."""
    try:
        old = read_run(path)
    except (RunLogError, OSError):
        old = recover(path)
    meta = old.metadata.get("run", {})
    fresh = path.with_suffix(".mcap.completing")
    fresh.unlink(missing_ok=True)
    new = RunLog(fresh, run_id=run["id"], spec=run["spec"], fs=float(meta.get("fs", 30000.0)),
                 t0_ns=int(meta["t0_ns"]) if "t0_ns" in meta else None,
                 per_sample=len(next(iter(columns.values()), ())) <= PER_SAMPLE_LIMIT)
    try:
        for event in old.events:
            new.write_event(event["state"], event.get("reason") or None, k=0)
        new.write_columns(columns, 0)
        new.write_event("log_completed", "every sample from the control service's record after a backend restart")
        new.write_event("interrupted", run.get("reason"))
    finally:
        new.close()
    os.replace(fresh, path)


def main(argv: list[str]) -> int:
    log_path, run_file, spool = (Path(arg) for arg in argv)
    with np.load(spool) as stored:
        columns = {name.replace("__", "."): stored[name] for name in stored.files}
    rewrite_log(log_path, json.loads(run_file.read_text()), columns)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
