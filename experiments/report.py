"""A batch's report: every run's metrics beside the paper's numbers, figures as inline SVG.

:func:`build_report` turns the finished batch (``GET /api/batches/{id}``) and what was
read back for each run into the report's data (``report.json``: the table as data, for
the README); :func:`write_report` writes ``index.html`` (table + figures), ``report.json``
and ``table.md`` (the same table in Markdown) into one directory.

Figures (from ``GET /api/runs/{id}/data``, decimated for display):

* identification, per axis: the validation record's measured output against each
  model's free-run simulation, and each model's error (measured − simulated) — XT Fig. 7;
* tracking, per axis: reference and measured, and the tracking error r − y over the whole
  run and after the scoring starts (10 ms after the reference starts) — XT Fig. 8(a–c);
* a tracking run on two axes: the XY trajectory, measured over the reference — XT Fig. 8(d).
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from html import escape
from pathlib import Path
from typing import Any

from experiments.paper import paper_numbers, verdict
from experiments.svg import Series, line_chart

SCORED_AFTER_MS = 10.0  # piezolab.metrics.tracking_metrics scores max/RMS after the first 10 ms

# Columns of the table: (metric key, header); a row shows the ones it has.
# The last seven are a compound run's certificate (CC Theorem 1, flattened from metrics.<axis>.certificate).
METRIC_COLUMNS = (("max_err_um", "max |err| µm"), ("rms_err_um", "RMS err µm"), ("fit_pct", "fit %"),
                  ("settle_ms", "settle ms"), ("passes", "passes (last scored)"),
                  ("per_pass_max_err_um", "max |err| per pass µm"), ("gamma", "γ"), ("eta", "η"),
                  ("epsilon", "ε V"), ("bound", "√(α/γ)"), ("radius_min", "smallest radius µm"),
                  ("radius_over_error", "radius / error"), ("informative", "informative"),
                  ("inside_bound", "‖X‖ inside"))


@dataclass
class ValidationTrace:
    """One axis of an identification run: the validation record and each model's simulation of it."""

    fs: float
    k: list[int]
    measured: list[float]
    predictions: dict[str, list[float]]  # method -> simulated output on the same samples


@dataclass
class RunResult:
    """One run of a batch and what was read back for its figures."""

    run: dict[str, Any]  # GET /api/runs/{id}
    data: dict[str, Any] | None = None  # GET /api/runs/{id}/data
    validation: dict[str, ValidationTrace] = field(default_factory=dict)  # identification runs, per axis
    scored_from_k: int | None = None  # tracking: first sample of the reference (after pre-positioning)


def _number(value: Any) -> float | None:
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        return None
    return float(value)


def _rows_of(result: RunResult) -> list[dict[str, Any]]:
    run = result.run
    metrics = run.get("metrics") or {}
    spec = run.get("spec") or {}
    ref = run.get("ref") or spec.get("ref") or run["id"]
    base = {"ref": ref, "run": run["id"], "kind": run["kind"], "stage": run.get("stage"), "status": run["status"],
            "reason": run.get("reason")}
    rows = []
    if run["kind"] == "identification":
        methods = spec.get("methods") or ["sandwich", "hammerstein", "pi", "arx"]
        for axis in spec.get("axes") or {}:
            for method in methods:
                ours = (metrics.get(axis) or {}).get(method) or {}
                rows.append({**base, "axis": axis, "item": method, "paper_key": method,
                             "metrics": {k: v for k, v in ours.items() if _number(v) is not None}})
    else:
        axes = list(spec.get("axes") or {})
        for axis in axes:
            ours = dict(metrics.get(axis) or {})
            # A compound run's certificate (CC Theorem 1) sits beside the tracking figures.
            ours.update({k: v for k, v in (ours.pop("certificate", None) or metrics.get("certificate") or {}).items()})
            per_pass = ours.get("per_pass_max_err_um")  # a repeated reference: one max error per pass
            if isinstance(per_pass, list):
                ours["per_pass_max_err_um"] = ", ".join(_fmt(v) for v in per_pass)
            controller = ((spec.get("axes") or {}).get(axis) or {}).get("controller") or {}
            rows.append({**base, "axis": axis, "item": controller.get("type", "?"), "paper_key": ref,
                         "metrics": {k: v for k, v in ours.items()
                                     if _number(v) is not None or isinstance(v, bool | str)}})
    for row in rows:
        key = row.pop("paper_key")
        row["paper"] = [{**number.to_json(), "ours": _number(row["metrics"].get(number.metric)),
                         "verdict": verdict(number, _number(row["metrics"].get(number.metric)))}
                        for number in paper_numbers(run["kind"], key)]
    return rows


def build_report(batch: dict[str, Any], results: list[RunResult], *, date: str, machine: str,
                 software: str = "") -> dict[str, Any]:
    """The report's data: batch, provenance, one row per (run, axis, model), failed runs with reasons."""
    rows = [row for result in results for row in _rows_of(result)]
    failed = [{"ref": r.run.get("ref"), "run": r.run["id"], "status": r.run["status"], "reason": r.run.get("reason")}
              for r in results if r.run["status"] != "succeeded"]
    return {"batch": {"id": batch.get("id"), "name": batch.get("name"), "description": batch.get("description", ""),
                      "status": batch.get("status")},
            "date": date, "machine": machine, "software": software, "rows": rows, "failed": failed}


# ---------------------------------------------------------------------------- figures


def _ms(k: list[int] | list[float], fs: float, start: int = 0) -> list[float]:
    return [(float(i) - start) / fs * 1e3 for i in k]


def _column(data: dict[str, Any], name: str) -> list[float] | None:
    values = (data.get("columns") or {}).get(name)
    # The data endpoint writes a NaN sample as null (JSON has no NaN).
    return None if values is None else [math.nan if v is None else float(v) for v in values]


def validation_figures(ref: str, axis: str, trace: ValidationTrace) -> list[tuple[str, str]]:
    """XT Fig. 7(a, b): measured vs each model on the validation record, and each model's error."""
    t = _ms(trace.k, trace.fs, trace.k[0] if trace.k else 0)
    outputs = [Series("measured", t, trace.measured, color="#000000")]
    errors = []
    for method, predicted in trace.predictions.items():
        outputs.append(Series(method, t, predicted, dashed=True))
        errors.append(Series(method, t, [m - p for m, p in zip(trace.measured, predicted)]))
    title = f"{ref}: validation record, {axis} axis"
    figures = [(title, line_chart(outputs, title=f"{title}: measured and simulated (XT Fig. 7a)",
                                  x_label="time (ms)", y_label="position (µm)"))]
    if errors:
        figures.append((f"{title}: error", line_chart(errors, title=f"{title}: measured − simulated (XT Fig. 7b)",
                                                      x_label="time (ms)", y_label="error (µm)")))
    return figures


def tracking_figures(ref: str, data: dict[str, Any], axes: list[str], scored_from_k: int = 0) -> list[tuple[str, str]]:
    """XT Fig. 8(a–d): reference and measured, the error (whole run, then once scored), XY."""
    fs, k = float(data["fs"]), data["k"]
    t = _ms(k, fs, scored_from_k)
    figures = []
    for axis in axes:
        reference, measured = _column(data, f"{axis}.reference"), _column(data, f"{axis}.measured")
        if reference is None or measured is None:
            continue
        error = _column(data, f"{axis}.error") or [r - y for r, y in zip(reference, measured)]
        title = f"{ref}: {axis} axis"
        figures.append((f"{title}: tracking", line_chart(
            [Series("reference", t, reference, color="#000000", dashed=True), Series("measured", t, measured)],
            title=f"{title}: reference and measured (XT Fig. 8a)", x_label="time from the reference start (ms)",
            y_label="position (µm)")))
        figures.append((f"{title}: error", line_chart(
            [Series("r − y", t, error, color="#D55E00")], title=f"{title}: tracking error, whole run (XT Fig. 8b, c)",
            x_label="time from the reference start (ms)", y_label="error (µm)")))
        scored = [i for i, ms in enumerate(t) if ms >= SCORED_AFTER_MS]
        if scored:
            figures.append((f"{title}: scored error", line_chart(
                [Series("r − y", [t[i] for i in scored], [error[i] for i in scored], color="#D55E00")],
                title=f"{title}: tracking error after {SCORED_AFTER_MS:g} ms (scored part)",
                x_label="time from the reference start (ms)", y_label="error (µm)")))
    if len(axes) >= 2:
        (ax, ay) = axes[:2]
        columns = [_column(data, f"{a}.{s}") for a in (ax, ay) for s in ("reference", "measured")]
        if all(c is not None for c in columns):
            rx, mx, ry, my = columns
            figures.append((f"{ref}: XY", line_chart(
                [Series("reference", rx, ry, color="#000000", dashed=True), Series("measured", mx, my)],
                title=f"{ref}: {ax}{ay} trajectory (XT Fig. 8d)", x_label=f"{ax} (µm)", y_label=f"{ay} (µm)",
                height=420, equal_aspect=True)))
    return figures


def figures_of(result: RunResult) -> list[tuple[str, str]]:
    run = result.run
    ref = run.get("ref") or run["id"]
    if run["kind"] == "identification":
        return [fig for axis, trace in result.validation.items() for fig in validation_figures(ref, axis, trace)]
    if result.data is None:
        return []
    return tracking_figures(ref, result.data, list((run.get("spec") or {}).get("axes") or {}),
                            result.scored_from_k or 0)


# ---------------------------------------------------------------------------- writing


def _fmt(value: Any) -> str:
    if isinstance(value, bool):
        return "yes" if value else "no"
    number = _number(value)
    if number is None:
        return "—" if value is None else str(value)
    return f"{number:.4g}" if abs(number) >= 1e-3 or number == 0 else f"{number:.3e}"


def _paper_cell(row: dict[str, Any]) -> str:
    items = []
    for p in row["paper"]:
        tail = f" — ours {p['verdict']}" if p["verdict"] else ""
        items.append(f"{p['metric']}: {p['stated']} ({p['source']}){tail}")
    return "; ".join(items) or "not in the paper"


def markdown_table(report: dict[str, Any]) -> str:
    """The report's table in Markdown (what the README quotes), with date and machine."""
    shown = [(key, head) for key, head in METRIC_COLUMNS if any(key in r["metrics"] for r in report["rows"])]
    lines = [f"Batch `{report['batch']['name']}` ({report['batch'].get('status')}), {report['date']}, "
             f"{report['machine']}", "",
             # headers escaped like the cells: "max |err|" would otherwise split its column
             "| run | axis | model / controller | status | " + " | ".join(h.replace("|", "\\|") for _, h in shown)
             + " | paper |",
             "|---|---|---|---|" + "---|" * len(shown) + "---|"]
    for r in report["rows"]:
        cells = [r["ref"], r["axis"], r["item"], r["status"], *(_fmt(r["metrics"].get(k)) for k, _ in shown),
                 _paper_cell(r)]
        lines.append("| " + " | ".join(str(c).replace("|", "\\|") for c in cells) + " |")
    return "\n".join(lines) + "\n"


def render_html(report: dict[str, Any], figures: list[tuple[str, str]]) -> str:
    shown = [(key, head) for key, head in METRIC_COLUMNS if any(key in r["metrics"] for r in report["rows"])]
    b = report["batch"]
    head = "".join(f"<th>{escape(h)}</th>" for h in ("run", "axis", "model / controller", "status",
                                                      *(h for _, h in shown), "paper"))
    body = []
    for r in report["rows"]:
        cells = [r["ref"], r["axis"], r["item"], r["status"] + (f": {r['reason']}" if r.get("reason") else ""),
                 *(_fmt(r["metrics"].get(k)) for k, _ in shown), _paper_cell(r)]
        css = "" if r["status"] == "succeeded" else ' class="failed"'
        body.append(f"<tr{css}>" + "".join(f"<td>{escape(str(c))}</td>" for c in cells) + "</tr>")
    failed = "".join(f"<li>{escape(str(f['ref']))} ({escape(f['run'])}): {escape(f['status'])} — "
                     f"{escape(str(f['reason'] or ''))}</li>" for f in report["failed"])
    extras = []
    for r in report["rows"]:
        text = r["metrics"].get("explanation")
        if isinstance(text, str):
            extras.append(f"<p><b>{escape(r['ref'])}</b>: {escape(text)}</p>")
    sections = "\n".join(f'<figure id="fig-{i}">{svg}<figcaption>{escape(title)}</figcaption></figure>'
                         for i, (title, svg) in enumerate(figures, 1))
    return f"""<!doctype html>
<html lang="en"><head><meta charset="utf-8"><title>{escape(str(b['name']))} — piezolab report</title>
<style>
body {{ font-family: sans-serif; margin: 2em; max-width: 1100px; }}
table {{ border-collapse: collapse; font-size: 13px; }}
th, td {{ border: 1px solid #ccc; padding: 3px 6px; text-align: left; vertical-align: top; }}
tr.failed td {{ background: #fdd; }}
figure {{ margin: 1.5em 0; }}
figcaption {{ font-size: 12px; color: #555; }}
</style></head><body>
<h1>{escape(str(b['name']))}</h1>
<p>{escape(str(b.get('description') or ''))}</p>
<p>Batch {escape(str(b['id']))}, {escape(str(b.get('status')))}; {escape(report['date'])};
{escape(report['machine'])}{'; ' + escape(report['software']) if report.get('software') else ''}.</p>
<h2>Metrics beside the paper</h2>
<table><thead><tr>{head}</tr></thead><tbody>
{''.join(body)}
</tbody></table>
{'<h2>Runs that did not succeed</h2><ul>' + failed + '</ul>' if failed else ''}
{''.join(extras)}
<h2>Figures</h2>
{sections or '<p>No figures: no run recorded data.</p>'}
</body></html>
"""


def write_report(report: dict[str, Any], figures: list[tuple[str, str]], out_dir: Path) -> Path:
    """Write index.html, report.json and table.md into ``out_dir``; return index.html's path."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    (out_dir / "report.json").write_text(json.dumps(report, indent=1, ensure_ascii=False) + "\n", encoding="utf-8")
    (out_dir / "table.md").write_text(markdown_table(report), encoding="utf-8")
    index = out_dir / "index.html"
    index.write_text(render_html(report, figures), encoding="utf-8")
    return index
