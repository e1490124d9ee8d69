"""Runs: experiments on a stage, queued per stage, stored in SQLite, logged as MCAP (docs/rest.md).

    schemas.py         run and batch specs, the public shape of a run
    plan.py            the signals and references a run plays, designed and checked at submission
    store.py           SQLite index of runs, batches, models and datasets
    manager.py         queue per stage, worker threads, states, abort
    activity.py        what a running run can do: log samples, report progress, check for abort
    identification.py  the identification run's steps
    tracking.py        the tracking run's steps (through the control service)
    events.py          run events for live watchers, decimation for display
"""

from backend.runs.manager import RunManager
from backend.runs.schemas import BatchCreate, IdentificationRunCreate, RunCreate, TrackingRunCreate

__all__ = ["RunManager", "RunCreate", "IdentificationRunCreate", "TrackingRunCreate", "BatchCreate"]
