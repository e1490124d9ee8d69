"""``piezolab batch FILE``: submit a batch spec over REST, follow its runs, write the report.

Only the standard library talks HTTP here (urllib): the batch tool must run wherever
Python does, next to the stack or on an analyst's laptop. Progress is followed by
polling ``GET /api/batches/{id}`` (the ``/api/events`` WebSocket would need a WebSocket
client, which is not a dependency); a line is printed whenever a run changes state or
phase (its ``message``).
"""

from __future__ import annotations

import json
import os
import math
import platform
import time
import urllib.error
import urllib.parse
import urllib.request
from dataclasses import dataclass
from datetime import datetime, timezone
from pathlib import Path
from typing import Any, Callable

from experiments.report import RunResult, ValidationTrace, build_report, figures_of, markdown_table, write_report
from experiments.specs import load_batch

TERMINAL = ("succeeded", "failed", "aborted", "interrupted")
DATA_POINTS = 2000  # tracking figures: the data endpoint's decimated display resolution
VALIDATION_POINTS_MAX = 60000  # identification runs: every sample, so the 0.1 ms pulses show


class ApiError(RuntimeError):
    """An HTTP error reply of the backend, with its one error body."""

    def __init__(self, status: int, body: Any, what: str) -> None:
        self.status, self.body = status, body
        error = body.get("error") if isinstance(body, dict) else None
        detail = error.get("message") if isinstance(error, dict) else str(body)[:300]
        super().__init__(f"{what}: HTTP {status}: {detail}")


@dataclass
class Api:
    """The few REST calls the batch tool makes (docs/rest.md)."""

    url: str
    token: str | None = None
    timeout_s: float = 60.0

    def call(self, method: str, path: str, body: bytes | None = None, content_type: str = "application/json") -> Any:
        headers = {"Accept": "application/json"}
        if body is not None:
            headers["Content-Type"] = content_type
        if self.token:
            headers["Authorization"] = f"Bearer {self.token}"
        request = urllib.request.Request(self.url.rstrip("/") + path, data=body, method=method, headers=headers)
        try:
            with urllib.request.urlopen(request, timeout=self.timeout_s) as response:
                return json.loads(response.read())
        except urllib.error.HTTPError as error:
            raw = error.read()
            try:
                parsed = json.loads(raw)
            except ValueError:
                parsed = raw.decode("utf-8", "replace")
            raise ApiError(error.code, parsed, f"{method} {path}") from None
        except urllib.error.URLError as error:
            raise ConnectionError(f"{method} {self.url}{path}: cannot reach the backend ({error.reason})") from None

    def get(self, path: str, **query: Any) -> Any:
        suffix = ("?" + urllib.parse.urlencode(query)) if query else ""
        return self.call("GET", path + suffix)


def submit(api: Api, toml_text: str) -> dict[str, Any]:
    """``POST /api/batches`` with the TOML document itself → ``{"id", "name", "runs"}``."""
    return api.call("POST", "/api/batches", toml_text.encode("utf-8"), content_type="application/toml")


def _line(run: dict[str, Any]) -> str:
    label = run.get("ref") or run["id"]
    text = f"  {label:<20} {run['status']:<11} {float(run.get('progress') or 0):4.0%}"
    if run.get("message"):
        text += f"  {run['message']}"
    if run.get("reason"):
        text += f"  ({run['reason']})"
    return text


def follow(api: Api, batch_id: str, out: Callable[[str], None], poll_s: float = 0.5) -> dict[str, Any]:
    """Poll the batch until every run has ended; print a line per run state or phase change."""
    seen: dict[str, tuple[str, str]] = {}
    while True:
        batch = api.get(f"/api/batches/{batch_id}")
        for run in batch["runs"]:
            state = (run["status"], run.get("message") or "")
            if seen.get(run["id"]) != state:
                seen[run["id"]] = state
                out(_line(run))
        if all(run["status"] in TERMINAL for run in batch["runs"]):
            return batch
        time.sleep(poll_s)


def _finite_or_nan(values: list[Any]) -> list[float]:
    return [math.nan if v is None else float(v) for v in values]


def validation_traces(api: Api, run: dict[str, Any]) -> dict[str, ValidationTrace]:
    """Per axis, the validation record and each model's simulation of it, from the run's log.

    An identification run logs each model's free-run output on the validation record as
    ``<axis>.prediction/<method>`` (docs/mcap-layout.md), over the validation record's
    samples only: those samples are the rows where a prediction is present. Read at full
    resolution, so that the 0.1 ms pulses show.
    """
    points = min(max(int(run.get("samples") or 0), 1), VALIDATION_POINTS_MAX)
    data = api.get(f"/api/runs/{run['id']}/data", max_points=points)
    columns, k = data["columns"], data["k"]
    traces = {}
    for axis, models in (run.get("models") or {}).items():
        predicted = {method: columns[f"{axis}.prediction/{method}"] for method in models
                     if f"{axis}.prediction/{method}" in columns}
        rows = [i for i in range(len(k)) if any(values[i] is not None for values in predicted.values())]
        if not rows or f"{axis}.measured" not in columns:
            continue
        traces[axis] = ValidationTrace(
            fs=float(data["fs"]), k=[int(k[i]) for i in rows],
            measured=_finite_or_nan([columns[f"{axis}.measured"][i] for i in rows]),
            predictions={method: _finite_or_nan([values[i] for i in rows]) for method, values in predicted.items()})
    return traces


def collect(api: Api, batch: dict[str, Any]) -> list[RunResult]:
    """What the report needs of each run: the run, its data, validation traces."""
    results = []
    for run in batch["runs"]:
        result = RunResult(run=run)
        if run["status"] == "succeeded" and run.get("samples"):
            try:
                if run["kind"] == "identification":
                    result.validation = validation_traces(api, run)
                else:
                    result.data = api.get(f"/api/runs/{run['id']}/data", max_points=DATA_POINTS)
                    result.scored_from_k = int((run.get("summary") or {}).get("preposition_samples") or 0)
            except ApiError as error:  # a figure missing is no reason to lose the table
                result.run = {**run, "figure_error": str(error)}
        results.append(result)
    return results


def machine_description() -> str:
    cpu = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass

    return f"{cpu}, {os.cpu_count()} cores, Python {platform.python_version()}, {platform.system()} {platform.release()}"


def run_batch_file(path: str | Path, *, url: str, token: str | None = None, report_dir: str | Path = "var/reports",
                   wait: bool = True, out: Callable[[str], None] = print, poll_s: float = 0.5) -> int:
    """Submit, follow, report; the exit status is 1 when a run did not succeed (each named, with its reason)."""
    spec = load_batch(path)
    api = Api(url, token)
    accepted = submit(api, Path(path).read_text(encoding="utf-8"))
    out(f"batch {accepted['id']} ({accepted['name']}): {len(accepted['runs'])} runs queued at {url}")
    if not wait:
        for run in accepted["runs"]:
            out(f"  {run.get('ref') or run['id']:<20} {run['status']}  /api/runs/{run['id']}")
        return 0
    batch = follow(api, accepted["id"], out, poll_s=poll_s)
    batch.setdefault("description", spec.get("description", ""))
    results = collect(api, batch)
    health = api.get("/api/health")
    report = build_report(batch, results, date=datetime.now(timezone.utc).strftime("%Y-%m-%dT%H:%M:%SZ"),
                          machine=machine_description(), software=f"piezolab {health.get('version', '?')}")
    figures = [figure for result in results for figure in figures_of(result)]
    index = write_report(report, figures, Path(report_dir) / spec["name"])
    out(markdown_table(report))
    out(f"report: {index} ({len(figures)} figures)")
    for failed in report["failed"]:
        out(f"run {failed['ref'] or failed['run']} ({failed['run']}) {failed['status']}: {failed['reason']}")
    return 1 if report["failed"] else 0
