"""``/api/runs``: submit, list, read, abort runs; their logs and data; live WebSockets (docs/rest.md)."""

from __future__ import annotations

import asyncio
import json
from pathlib import Path
from typing import Annotated, Any, Literal

import numpy as np
from fastapi import APIRouter, Body, Query, Response, WebSocket, WebSocketDisconnect
from fastapi.responses import FileResponse
from pydantic import BaseModel, Field, TypeAdapter

from backend.deps import RunsDep, SettingsDep
from backend.errors import ApiError, ErrorBody, FieldErrorBody, NotFound
from backend.runs.events import _finite_list
from backend.runs.schemas import TERMINAL_STATUSES, RunAccepted, RunCreate, RunKind, RunPublic, RunsPublic, RunStatus
from backend.runs.columns_cache import load as finished_columns
from piezolab.decimation import envelope, path_indices, with_tracking_error
from runlog.read import recover

router = APIRouter(tags=["runs"])

MAX_DATA_POINTS = 20_000


class RunData(BaseModel):
    fs: float
    n_samples: int = Field(description="Samples in the whole log (not only the range asked for).")
    decimation: int
    k: list[int] = Field(description="The sample index of each value returned.")
    columns: dict[str, list[float | None]]
    complete: bool
    start: int = Field(0, description="First sample of the range returned.")
    end: int = Field(0, description="End (exclusive) of the range returned.")
    mode: str = Field("stride", description="How it was decimated: stride, envelope or path.")


@router.post("/runs", response_model=RunAccepted, status_code=201,
             responses={409: {"model": ErrorBody, "description": "The stage is busy and the spec asked not to queue"}})
def create_run(spec: Annotated[RunCreate, Body()], response: Response, runs: RunsDep) -> RunAccepted:
    """Queue a run on its stage (FIFO behind the stage's other runs); 422 names the field at fault.

    Everything is checked before the run is queued: the spec's shape here, then the manager's
    checks against the stage (its axes, ranges, capabilities and controllers) and the models.
    """
    # The manager checks from JSON (the batches and the viser panels hand it JSON too). A sync
    # route: FastAPI runs it in a worker thread, since the checks query the bus.
    run = runs.submit(spec.model_dump(mode="json", exclude_unset=True))
    response.headers["Location"] = f"/api/runs/{run['id']}"
    return RunAccepted(id=run["id"], status=run["status"])


class RunCheck(BaseModel):
    ok: bool = Field(description="True: POST /api/runs would accept this spec now (else the reply is the 422).")
    kind: RunKind
    stage: str


@router.post("/runs/check", response_model=RunCheck)
def check_run(spec: Annotated[RunCreate, Body()], runs: RunsDep) -> RunCheck:
    """Check a run spec as ``POST /api/runs`` does (types, stage, signals, models) without queueing it:
    the console's forms ask while the person edits, and keep their submit button off while it is a 422.
    A sync route, like ``POST /api/runs``: the checks query the bus from a worker thread."""
    parsed = runs.check(spec.model_dump(mode="json", exclude_unset=True))
    return RunCheck(ok=True, kind=parsed.kind, stage=parsed.stage)


@router.get("/runs", response_model=RunsPublic)
def read_runs(runs: RunsDep, status: RunStatus | None = None, kind: RunKind | None = None, stage: str | None = None,
              batch: str | None = None) -> RunsPublic:
    data = runs.list(status=status, kind=kind, stage=stage, batch=batch)
    return RunsPublic(data=data, count=len(data))


@router.get("/runs/{run_id}", response_model=RunPublic)
def read_run_public(run_id: str, runs: RunsDep) -> dict[str, Any]:
    return runs.get(run_id)


@router.post("/runs/{run_id}/abort", response_model=RunPublic,
             responses={409: {"description": "The run has already ended"}})
def abort_run(run_id: str, runs: RunsDep) -> dict[str, Any]:
    return runs.abort(run_id)


def _log_path(runs, settings, run_id: str) -> Path:
    run = runs.store.run(run_id)
    if run is None:
        raise NotFound(f"run {run_id!r} not found")
    if not run.get("log"):
        raise NotFound(f"run {run_id!r} has no log yet (status {run['status']})")
    path = Path(settings.data_dir) / run["log"]
    if not path.exists():
        raise NotFound(f"run {run_id!r}: its log file is missing")
    return path


@router.get("/runs/{run_id}/log", response_class=FileResponse,
            responses={200: {"content": {"application/octet-stream": {}}, "description": "The run's MCAP log"}})
def read_run_log(run_id: str, runs: RunsDep, settings: SettingsDep) -> FileResponse:
    path = _log_path(runs, settings, run_id)
    return FileResponse(path, media_type="application/octet-stream", filename=f"{run_id}.mcap")


@router.get("/runs/{run_id}/data", response_model=RunData)
def read_run_data(run_id: str, runs: RunsDep, settings: SettingsDep,
                  max_points: Annotated[int, Query(ge=10, le=MAX_DATA_POINTS)] = 2000,
                  start: Annotated[int, Query(ge=0)] = 0, end: Annotated[int | None, Query(ge=1)] = None,
                  decimate: Literal["stride", "envelope", "path"] = "stride",
                  columns: Annotated[str | None, Query(description="Comma-separated column names (default: all).")] = None,
                  ) -> RunData:
    """The recorded columns, samples ``start`` … ``end`` (default: all), decimated for display to about
    ``max_points`` (a range of up to ``max_points`` samples comes whole). ``decimate``: ``stride``
    (every ``decimation``-th sample), ``envelope`` (each bucket's min and max, for time plots) or
    ``path`` (the samples where an XY path moves on, for y against x; piezolab/decimation.py).
    A tracking record's ``<axis>.error`` (reference − measured) is among the columns."""
    path = _log_path(runs, settings, run_id)
    running = runs.store.run(run_id)["status"] not in TERMINAL_STATUSES
    wanted = [name for name in columns.split(",") if name] if columns is not None else None
    # What to read: the columns asked for, and for a derived <axis>.error its reference and measured.
    stored = None if wanted is None else {base for name in wanted for base in (
        (name, f"{name.split('.')[0]}.reference", f"{name.split('.')[0]}.measured") if name.endswith(".error") else (name,))}
    if running:
        data = recover(path)
        all_columns, fs, complete = data.columns, data.fs or 0.0, data.complete
    else:
        all_columns, fs, complete = finished_columns(path, stored)
    all_columns = with_tracking_error(all_columns)
    n = max((len(v) for v in all_columns.values()), default=0)
    if wanted is not None:
        unknown = [name for name in wanted if name not in all_columns]
        if unknown:
            raise ApiError(422, "validation_error", f"columns: no column {unknown[0]!r} in this run's log",
                           [FieldErrorBody(field="columns", message=f"unknown column {unknown[0]!r} (without "
                                                                    "columns= the reply has every column of the log)")])
        all_columns = {name: all_columns[name] for name in wanted}
    stop = n if end is None else min(end, n)
    if start >= max(stop, 1) and n:
        raise ApiError(422, "validation_error", f"start: {start} is not below the end of the range ({stop})",
                       [FieldErrorBody(field="start", message=f"must be below {stop}", limit=stop - 1)])
    chosen = {name: np.asarray(values)[start:stop] for name, values in all_columns.items()}
    step = max(1, -(-(stop - start) // max_points))
    if decimate == "stride" or stop - start <= max_points:
        k, shown = np.arange(0, stop - start, step), {name: values[::step] for name, values in chosen.items()}
    elif decimate == "envelope":
        k, shown = envelope(chosen, max_points)
    else:
        axes = sorted({name.split(".")[0] for name in chosen})
        pairs = [(chosen[f"{axes[0]}.{signal}"], chosen[f"{axes[1]}.{signal}"]) for signal in ("measured", "reference")
                 if len(axes) >= 2 and f"{axes[0]}.{signal}" in chosen and f"{axes[1]}.{signal}" in chosen]
        k = path_indices(pairs, max_points) if pairs else np.arange(0, stop - start, step)
        shown = {name: values[k] for name, values in chosen.items()}
    return RunData(fs=fs, n_samples=n, decimation=step, k=[int(i) + start for i in k],
                   columns={name: _finite_list(values) for name, values in shown.items()},
                   complete=complete, start=start, end=stop, mode=decimate if stop - start > max_points else "stride")


async def _stream(websocket: WebSocket, runs, run_id: str | None) -> None:
    """Send the hub's events (of one run, or all state changes) until the client leaves."""
    loop = asyncio.get_running_loop()
    queue: asyncio.Queue = asyncio.Queue(maxsize=1000)

    def on_event(event: dict[str, Any]) -> None:
        if run_id is None and event["type"] != "state":
            return
        if run_id is not None and event.get("run_id", event.get("run", {}).get("id")) != run_id:
            return

        def put() -> None:
            if queue.full():  # a slow browser loses live samples, never state changes
                if event["type"] != "state":
                    return
                queue.get_nowait()
            queue.put_nowait(event)
        loop.call_soon_threadsafe(put)

    unsubscribe = runs.subscribe(on_event)

    async def send_events() -> None:
        if run_id is not None:
            run = runs.get(run_id)
            await websocket.send_text(json.dumps({"type": "state", "run": run}))
            if run["status"] in TERMINAL_STATUSES:
                return
        while True:
            event = await queue.get()
            await websocket.send_text(json.dumps(event))
            if run_id is not None and event["type"] == "state" and event["run"]["status"] in TERMINAL_STATUSES:
                return

    async def until_client_leaves() -> None:
        # Reading is how a server learns that the client went away (or that uvicorn is
        # shutting down); without it a quiet socket's task would live for ever.
        while (await websocket.receive())["type"] != "websocket.disconnect":
            pass

    sender, watcher = asyncio.create_task(send_events()), asyncio.create_task(until_client_leaves())
    try:
        done, _ = await asyncio.wait({sender, watcher}, return_when=asyncio.FIRST_COMPLETED)
        if sender in done:
            sender.result()  # raise what went wrong while sending, if anything
            await websocket.close()
    except (WebSocketDisconnect, RuntimeError):
        pass  # the client left while we were sending
    finally:
        for task in (sender, watcher):
            task.cancel()
        unsubscribe()


@router.websocket("/runs/{run_id}/live")
async def run_live(websocket: WebSocket, run_id: str) -> None:
    runs = websocket.app.state.runs
    await websocket.accept()
    if runs.store.run(run_id) is None:
        await websocket.send_text(json.dumps({"type": "error", "error": {"code": "not_found",
                                                                          "message": f"run {run_id!r} not found"}}))
        await websocket.close(code=4404)
        return
    await _stream(websocket, runs, run_id)


@router.websocket("/events")
async def events(websocket: WebSocket) -> None:
    await websocket.accept()
    await _stream(websocket, websocket.app.state.runs, None)
