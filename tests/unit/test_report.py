"""The batch report writer on recorded data: runs of the real plants, in the REST shapes.

The data are what ``GET /api/runs/{id}/data`` returns (``{"fs", "n_samples",
"decimation", "k", "columns"}``), filled from real records: a PID tracking the XT
reference on ``xt-stage`` (X and XY), and an ARX model fitted on the swept sine and
simulated on the validation record.
"""

import json
import math
import xml.etree.ElementTree as ET

import numpy as np
import pytest

from experiments.paper import TRACKING, paper_numbers, verdict
from experiments.report import RunResult, ValidationTrace, build_report, figures_of, markdown_table, write_report
from experiments.svg import Series, line_chart, nice_ticks
from piezolab.control.pid import PID
from piezolab.control.tracking import run_tracking
from piezolab.identify.baselines import ARXEstimator
from piezolab.metrics import tracking_metrics, validation_metrics
from piezolab.plants import make_plant
from piezolab.signals import XT_Y_SHIFT, design

FS = 30000.0
SVG = "{http://www.w3.org/2000/svg}"


def _data(columns: dict[str, np.ndarray], every: int = 1) -> dict:
    """A record in the shape of GET /api/runs/{id}/data (every ``every``-th sample, NaN as null)."""
    n = len(next(iter(columns.values())))
    k = list(range(0, n, every))
    return {"fs": FS, "n_samples": n, "decimation": every, "k": k,
            "columns": {name: [None if not math.isfinite(v) else float(v) for v in values[::every]]
                        for name, values in columns.items()}}


@pytest.fixture(scope="module")
def tracking_runs():
    """A PID on X and on XY (the Y reference r(k + 79)), 1500 samples of the XT reference, 3 µm offset."""
    ref = {"x": design("xt_reference", {"n_samples": 1500}, FS).samples,
           "y": design("xt_reference", {"n_samples": 1500, "shift": XT_Y_SHIFT}, FS).samples}
    out = []
    for ref_name, axes in (("pid", ("x",)), ("sandwich_imc_xy", ("x", "y"))):
        record = run_tracking(make_plant("xt-stage", seed=0), {a: PID(kp=0.39, ki=0.12, kd=0.31) for a in axes},
                              {a: ref[a] for a in axes}, initial_offset_um=3.0)
        metrics = {a: tracking_metrics(record.scored(a, "reference"), record.scored(a, "measured"), FS) for a in axes}
        run = {"id": f"run-{ref_name}", "kind": "tracking", "stage": "xt1", "ref": ref_name, "status": "succeeded",
               "metrics": metrics, "samples": record.n_samples,
               "spec": {"kind": "tracking", "stage": "xt1", "ref": ref_name,
                        "axes": {a: {"controller": {"type": "pid", "kp": 0.39}, "reference": {"type": "xt_reference"},
                                     "initial_offset_um": 3.0} for a in axes}},
               "summary": {"preposition_samples": record.preposition_samples}}
        columns = {name: values for name, values in record.columns.items() if name.split(".")[0] in axes}
        out.append(RunResult(run=run, data=_data(columns, every=3), scored_from_k=record.preposition_samples))
    return out


@pytest.fixture(scope="module")
def identification_run():
    """ARX fitted on the swept sine, scored on the validation record, both played on xt-stage."""
    sweep_u = design("swept_sine", {}, FS).samples
    val_u = design("xt_validation", {"n_samples": 2000}, FS).samples
    sweep = make_plant("xt-stage", seed=1).run(np.column_stack([sweep_u, np.zeros_like(sweep_u)])).columns
    val = make_plant("xt-stage", seed=2).run(np.column_stack([val_u, np.zeros_like(val_u)])).columns
    model = ARXEstimator().fit(sweep["x.applied"], sweep["x.measured"]).model_
    predicted = model.simulate(val["x.applied"])
    metrics = validation_metrics(val["x.measured"], predicted).to_dict()  # as the ident service reports it
    run = {"id": "run-ident", "kind": "identification", "stage": "xt1", "ref": "ident", "status": "succeeded",
           "metrics": {"x": {"arx": metrics, "pi": None}}, "models": {"x": {"arx": "m1"}},
           "spec": {"kind": "identification", "stage": "xt1", "ref": "ident", "methods": ["arx", "pi"],
                    "axes": {"x": {}}}}
    trace = ValidationTrace(fs=FS, k=list(range(len(val_u))), measured=val["x.measured"].tolist(),
                            predictions={"arx": predicted.tolist()})
    return RunResult(run=run, validation={"x": trace}), metrics


def _parse_svg(svg: str) -> ET.Element:
    root = ET.fromstring(svg)
    assert root.tag == f"{SVG}svg"
    return root


def test_tracking_figures_are_real_svg_with_the_recorded_samples(tracking_runs):
    pid = tracking_runs[0]
    figures = figures_of(pid)
    titles = [title for title, _ in figures]
    assert titles == ["pid: x axis: tracking", "pid: x axis: error", "pid: x axis: scored error"]
    tracking_svg = _parse_svg(figures[0][1])
    lines = tracking_svg.findall(f"{SVG}polyline")
    assert len(lines) == 2  # reference and measured, no gaps
    n_points = len(pid.data["k"])
    assert all(len(line.get("points").split()) == n_points for line in lines)
    # The scored error starts 10 ms (300 samples) after the reference: fewer points than the whole run.
    scored = _parse_svg(figures[2][1]).findall(f"{SVG}polyline")[0]
    start = pid.scored_from_k
    assert len(scored.get("points").split()) == sum(1 for k in pid.data["k"] if k - start >= 300)


def test_xy_run_gets_an_xy_trajectory_figure(tracking_runs):
    xy = tracking_runs[1]
    figures = dict(figures_of(xy))
    assert "sandwich_imc_xy: XY" in figures
    root = _parse_svg(figures["sandwich_imc_xy: XY"])
    assert "xy trajectory (XT Fig. 8d)" in root.find(f"{SVG}title").text
    measured = root.findall(f"{SVG}polyline")[1]
    first_x, first_y = (float(v) for v in measured.get("points").split()[0].split(","))
    assert first_x > 0 and first_y > 0


def test_table_puts_the_papers_numbers_beside_ours(tracking_runs, identification_run, tmp_path):
    ident, arx_metrics = identification_run
    batch = {"id": "batch-1", "name": "unit-report", "description": "recorded data", "status": "succeeded"}
    report = build_report(batch, [ident, *tracking_runs], date="2026-01-01T00:00:00Z", machine="test machine")
    rows = {(r["ref"], r["axis"], r["item"]): r for r in report["rows"]}
    assert rows[("ident", "x", "arx")]["metrics"]["max_err_um"] == pytest.approx(arx_metrics["max_err_um"])
    assert rows[("ident", "x", "arx")]["paper"] == []  # ARX is our baseline, not the paper's
    pi_paper = rows[("ident", "x", "pi")]["paper"][0]
    assert (pi_paper["stated"], pi_paper["source"]) == ("up to 3.0", "XT Fig. 7 (validation signal with ±10 V pulses)")
    pid = rows[("pid", "x", "pid")]
    assert [(p["metric"], p["value"], p["source"]) for p in pid["paper"]] == [
        ("max_err_um", 1.0, "XT Fig. 8(b)"), ("settle_ms", 170.0, "XT Fig. 8(b)")]
    ours = pid["metrics"]["max_err_um"]
    assert pid["paper"][0]["ours"] == ours
    assert pid["paper"][0]["verdict"] == ("better" if ours < 1.0 else "worse")
    assert {r["axis"] for r in report["rows"] if r["ref"] == "sandwich_imc_xy"} == {"x", "y"}

    figures = [f for result in (ident, *tracking_runs) for f in figures_of(result)]
    index = write_report(report, figures, tmp_path / "unit-report")
    html = index.read_text(encoding="utf-8")
    assert html.count("<svg") == len(figures) == 2 + 3 + 7  # validation 2, pid 3, xy 2×3 + XY
    assert "XT Fig. 8(b)" in html and "&gt; 170 (transition time)" in html
    assert json.loads((tmp_path / "unit-report" / "report.json").read_text())["rows"] == report["rows"]
    table = (tmp_path / "unit-report" / "table.md").read_text()
    assert table == markdown_table(report)
    assert f"| pid | x | pid | succeeded | {ours:.4g} |" in table


def test_validation_figure_plots_measured_and_each_model(identification_run):
    ident, _ = identification_run
    (title, svg), (error_title, error_svg) = figures_of(ident)
    assert title == "ident: validation record, x axis"
    legend = [t.text for t in _parse_svg(svg).iter(f"{SVG}text")]
    assert "measured" in legend and "arx" in legend
    assert len(_parse_svg(error_svg).findall(f"{SVG}polyline")) == 1


def test_failed_runs_are_listed_with_their_reason():
    run = {"id": "run-x", "kind": "tracking", "ref": "sandwich_imc", "status": "failed", "reason": "stage faulted",
           "spec": {"axes": {"x": {"controller": {"type": "imc"}}}}}
    report = build_report({"id": "b", "name": "n", "status": "failed"}, [RunResult(run=run)], date="d", machine="m")
    assert report["failed"] == [{"ref": "sandwich_imc", "run": "run-x", "status": "failed", "reason": "stage faulted"}]
    assert report["rows"][0]["paper"][0]["ours"] is None and report["rows"][0]["paper"][0]["verdict"] == ""


def test_nan_breaks_the_line_instead_of_drawing_to_zero():
    svg = line_chart([Series("y", [0, 1, 2, 3, 4], [1.0, 2.0, math.nan, 3.0, 4.0])], title="t", x_label="x",
                     y_label="y")
    lines = _parse_svg(svg).findall(f"{SVG}polyline")
    assert [len(line.get("points").split()) for line in lines] == [2, 2]


def test_nice_ticks_cover_the_range_with_round_steps():
    assert nice_ticks(0.0, 1.0) == [0.0, 0.2, 0.4, 0.6, 0.8, 1.0]
    assert nice_ticks(-0.013, 0.047, 4) == [0.0, 0.02, 0.04]
    assert nice_ticks(-3.0, 3.0, 5) == [-2.0, 0.0, 2.0]  # step 6/4 = 1.5 rounds up to 2
    with pytest.raises(ValueError, match="finite"):
        nice_ticks(0.0, math.inf)


def test_verdict_compares_in_the_papers_direction():
    sandwich_imc = paper_numbers("tracking", "sandwich_imc")
    assert [n.metric for n in sandwich_imc] == ["max_err_um", "settle_ms"]
    assert verdict(sandwich_imc[0], 0.011) == "better" and verdict(sandwich_imc[0], 0.2) == "worse"
    gamma = TRACKING["compound"][0]
    assert verdict(gamma, 0.0083) == "meets" and verdict(gamma, -1.0) == "fails"
    assert verdict(gamma, None) == ""
