"""Runs from the browser, on the real stack: an identification run and a tracking run
launched from the forms, their live plots receiving data, success and metrics, the models
page, the log download, re-run and abort (with its confirmation) and the stop button.

The module fixtures do what a person does (fill a form, press start, watch) and record
what the page showed; the tests check it. The runs are played on the simulated xt-stage.
"""

import json
from pathlib import Path

import pytest
from mcap.reader import make_reader
from playwright.sync_api import Page, expect

STAGE = "xt1"  # the stack's xt-stage (tests/browser/conftest.py)
RUN_TIMEOUT_MS = 300_000  # an identification (record + four fits) on a loaded 2-core machine
LONG_REFERENCE = 300_000  # samples (10 s at 30 kHz): long enough to be watched while it runs
VALIDATION_SAMPLES = 5_000  # the paper's validation signal (xt_validation)
ABORTED_REFERENCE = 6_000_000  # samples (200 s at 30 kHz): still running when the test stops it


def _run_id(page: Page) -> str:
    """The run the form just created (the page moves to its view), or fail with the error it shows."""
    page.wait_for_function("() => location.hash.startsWith('#/runs/') || document.querySelector('.error.visible')")
    errors = page.locator(".error.visible")
    assert errors.count() == 0, errors.all_inner_texts()
    page.wait_for_selector("#page[data-ready='run']")
    return page.url.rsplit("/", 1)[-1]


def _wait_for_status(page: Page, *statuses: str, timeout_ms: int = RUN_TIMEOUT_MS) -> str:
    selector = ", ".join(f"#run-header .badge[data-status='{status}']" for status in statuses)
    page.wait_for_selector(selector, timeout=timeout_ms)
    return page.locator("#run-header .badge").get_attribute("data-status")


def _points(page: Page, plot: str) -> int:
    return int(page.locator(f".plot[data-plot='{plot}']").get_attribute("data-points") or 0)


def _wait_for_live_samples(page: Page) -> int:
    page.wait_for_function("() => Number(document.querySelector('#live-state')?.dataset.received || 0) > 0",
                           timeout=RUN_TIMEOUT_MS)
    return int(page.locator("#live-state").get_attribute("data-received"))


@pytest.fixture(scope="module")
def identification(console):
    """An identification run on x started from the Identify form, watched until it ends."""
    with console.page() as page:
        console.goto(page, "launch/identification", "identification")
        page.select_option("#stage", STAGE)  # `piezolab up` also serves the cc-actuator stage cc1
        page.select_option("#axes", "x")
        page.fill("#run-name", "browser identification")
        page.click("#launch-identification")
        run_id = _run_id(page)
        status = _wait_for_status(page, "succeeded", "failed", "aborted", "interrupted")
        expect(page.locator("#metrics")).to_be_visible()
        seen = {"run": run_id, "status": status, "reason": page.locator("#run-header").inner_text(),
                "metrics": page.locator("#metrics").inner_text(), "models": page.locator("#run-models").inner_text(),
                "position_points": _points(page, "x: position and reference"),
                "command_points": _points(page, "x: command")}
        console.screenshot(page, "run-identification")
    run = console.stack.get(f"/api/runs/{run_id}")
    return {**seen, "api": run}


@pytest.fixture(scope="module")
def tracking(console, identification):
    """A sandwich-IMC tracking run on x and y: the reference designed in the signal designer
    (XT's reference, made long), the model of the identification run picked in the form."""
    sandwich = identification["api"]["models"]["x"]["sandwich"]
    with console.page() as page:
        console.goto(page, "signals", "signals")
        page.select_option("#signal-type", "xt_reference")
        page.fill("[data-field='params.n_samples']", str(LONG_REFERENCE))
        page.fill("[data-field='params.beta']", "2e-5")  # a slower chirp: it still moves after the first 5000 samples
        expect(page.locator("#preview-info")).to_have_attribute("data-samples", str(LONG_REFERENCE))
        page.click("#use-as-reference")
        page.wait_for_selector("#page[data-ready='tracking']")
        page.select_option("#stage", STAGE)
        page.select_option("#axes", "xy")
        page.select_option("#placement", "colocated")
        page.select_option("#controller-type", "imc")
        # The x sandwich model for both axes: the y axis of the simulated stage is close
        # enough for the IMC to track; the test is about the console, not the y model.
        page.select_option("#model-x", sandwich)
        page.select_option("#model-y", sandwich)
        page.select_option("#reference", "draft")
        page.fill("#run-name", "browser tracking")
        page.click("#launch-tracking")
        run_id = _run_id(page)
        received = _wait_for_live_samples(page)
        # While it runs, the plots draw what arrived (the XY plot needs both axes' samples).
        page.wait_for_function("() => Number(document.querySelector(\".plot[data-plot='XY trajectory (equal scales)']\")"
                               "?.dataset.points || 0) > 0", timeout=RUN_TIMEOUT_MS)
        live = {"received": received, "position_points": _points(page, "x: position and reference"),
                "xy_points": _points(page, "XY trajectory (equal scales)"),
                "status_while_live": page.locator("#run-header .badge").get_attribute("data-status")}
        console.screenshot(page, "run-tracking-live")
        status = _wait_for_status(page, "succeeded", "failed", "aborted", "interrupted")
        expect(page.locator("#metrics")).to_be_visible()
        seen = {"run": run_id, "status": status, "header": page.locator("#run-header").inner_text(),
                "metrics": page.locator("#metrics").inner_text(), "live": live,
                "error_points": _points(page, "tracking error (reference − measured)")}
        console.screenshot(page, "run-tracking")
    return {**seen, "api": console.stack.get(f"/api/runs/{run_id}")}


def test_identification_run_from_the_ui_succeeds_with_metrics_and_models(identification):
    assert identification["status"] == "succeeded", identification["reason"]
    metrics = identification["metrics"]
    for method in ("sandwich", "hammerstein", "pi", "arx"):
        assert method in metrics and method in identification["models"]
    assert "fit_pct" in metrics and "max_err_um" in metrics
    # The table shows the backend's figures (4 significant digits).
    fit = identification["api"]["metrics"]["x"]["sandwich"]["fit_pct"]
    assert f"{float(f'{fit:.4g}'):g}" in metrics
    # The recorded command and position are drawn (from the log, after the run).
    assert identification["position_points"] > 100 and identification["command_points"] > 100


def test_tracking_run_from_the_ui_plots_live_and_succeeds_with_metrics(tracking):
    live = tracking["live"]
    assert live["received"] > 0 and live["position_points"] > 0 and live["xy_points"] > 0
    assert tracking["status"] == "succeeded", tracking["header"]
    for figure in ("max_err_um", "rms_err_um"):
        assert figure in tracking["metrics"]
    metrics = tracking["api"]["metrics"]
    assert set(metrics) >= {"x", "y"}
    assert metrics["x"]["max_err_um"] < 1.0  # the sandwich IMC tracks the 30 µm peak-to-peak reference
    assert tracking["error_points"] > 100
    assert tracking["api"]["samples"] >= LONG_REFERENCE


def test_the_log_downloads_and_holds_every_sample(console, tracking, tmp_path):
    with console.page() as page:
        console.goto(page, f"runs/{tracking['run']}", "run")
        _wait_for_status(page, "succeeded")
        with page.expect_download() as download:
            page.click("#run-header [data-action='log']")
        path = tmp_path / "run.mcap"
        download.value.save_as(path)
    samples = {}
    with open(path, "rb") as f:
        reader = make_reader(f)
        for _, channel, message in reader.iter_messages(topics=["/x/position/block", "/y/position/block"]):
            samples[channel.topic] = samples.get(channel.topic, 0) + len(json.loads(message.data)["values"])
        metadata = [record.name for record in reader.iter_metadata()]
    assert download.value.suggested_filename == f"{tracking['run']}.mcap"
    assert samples == {"/x/position/block": tracking["api"]["samples"], "/y/position/block": tracking["api"]["samples"]}
    assert "run" in metadata


def test_models_page_compares_the_models_on_the_tracking_record(console, identification, tracking):
    with console.page() as page:
        console.goto(page, f"models?run={identification['run']}", "models")
        table = page.locator("#models")
        for model_id in identification["api"]["models"]["x"].values():
            expect(table.locator(f"input[data-model='{model_id}']")).to_be_checked()
        page.select_option("#record-source", "run")
        page.select_option("#record-run", tracking["run"])
        page.select_option("#record-axis", "x")
        # The tracking record is longer than the 20000 samples the data endpoint returns whole:
        # the page says so instead of simulating a decimated command.
        page.click("#simulate")
        expect(page.locator(".error.visible")).to_contain_text("more than the 20000")
        # The identification run's validation record: the last 5000 samples of its record
        # (backend/runs/plan.py plays degenerate, sweep, extras, held-out, validation, each from rest).
        page.select_option("#record-run", identification["run"])
        n = identification["api"]["samples"]
        page.fill("#record-from", str(n - VALIDATION_SAMPLES))
        page.click("#simulate")
        validation = page.locator("#validation")
        expect(validation).to_contain_text("sandwich")
        expect(validation).to_contain_text("arx")
        assert _points(page, "measured and simulated") > 0 and _points(page, "error (measured − simulated)") > 0
        rows = {row.locator("td").nth(1).inner_text(): row.locator("td").all_inner_texts()
                for row in validation.locator("tbody tr").all()}
        console.screenshot(page, "models")
    # The page's figures on that record are the backend's own validation figures (XT Fig. 7).
    for method, cells in rows.items():
        backend = identification["api"]["metrics"]["x"][method]
        assert float(cells[2]) == pytest.approx(backend["max_err_um"], rel=1e-3, abs=1e-6), method
        assert float(cells[4]) == pytest.approx(backend["fit_pct"], rel=1e-3), method


def _start_long_tracking_run(page: Page, console, model: str) -> str:
    """A co-located IMC run on x following a reference far longer than the test waits for."""
    console.goto(page, "signals", "signals")
    page.select_option("#signal-type", "xt_reference")
    page.fill("[data-field='params.n_samples']", str(ABORTED_REFERENCE))
    expect(page.locator("#preview-info")).to_have_attribute("data-samples", str(ABORTED_REFERENCE))
    page.click("#use-as-reference")
    page.wait_for_selector("#page[data-ready='tracking']")
    page.select_option("#stage", STAGE)
    page.select_option("#axes", "x")
    page.select_option("#model-x", model)
    page.select_option("#reference", "draft")
    page.fill("#run-name", "browser: to be stopped")
    page.click("#launch-tracking")
    return _run_id(page)


@pytest.fixture(scope="module")
def stopped(console, identification):
    """A long run started from the forms and stopped with the header's stop button while it ran."""
    with console.page() as page:
        run_id = _start_long_tracking_run(page, console, identification["api"]["models"]["x"]["sandwich"])
        page.select_option("#current-stage", STAGE)  # the header's stage: the one the stop button stops
        received = _wait_for_live_samples(page)
        page.click("#stop")
        status = _wait_for_status(page, "aborted", "succeeded", "failed", timeout_ms=60_000)
        reason = page.locator("#run-reason").inner_text() if page.locator("#run-reason").count() else ""
        console.screenshot(page, "run-aborted")
    return {"run": run_id, "received": received, "status": status, "reason": reason,
            "api": console.stack.get(f"/api/runs/{run_id}")}


def test_the_stop_button_aborts_the_running_run_on_the_stage(stopped):
    assert stopped["received"] > 0
    assert stopped["status"] == "aborted" and stopped["api"]["status"] == "aborted"
    assert stopped["reason"] and stopped["api"]["reason"] in stopped["reason"]
    assert 0 < stopped["api"]["samples"] < ABORTED_REFERENCE  # it stopped part way


def test_runs_table_rerun_then_abort_with_confirmation(console, tracking, stopped):
    with console.page() as page:
        console.goto(page, "runs", "runs")
        row = page.locator(f"tr[data-run='{tracking['run']}']")
        expect(row.locator(".badge")).to_have_attribute("data-status", "succeeded")
        expect(page.locator(f"tr[data-run='{stopped['run']}'] .badge")).to_have_attribute("data-status", "aborted")
        console.screenshot(page, "runs")
        page.locator(f"tr[data-run='{stopped['run']}'] [data-action='rerun']").click()  # the same long spec again
        rerun = _run_id(page)
        assert rerun not in (tracking["run"], stopped["run"])
        _wait_for_live_samples(page)  # it runs: samples arrive
        console.goto(page, "runs", "runs")
        new_row = page.locator(f"tr[data-run='{rerun}']")
        expect(new_row.locator(".badge")).to_have_attribute("data-status", "running")
        new_row.locator("[data-action='abort']").click()  # the confirmation dialog is accepted
        expect(new_row.locator(".badge")).to_have_attribute("data-status", "aborted", timeout=60_000)
    run = console.stack.get(f"/api/runs/{rerun}")
    assert run["status"] == "aborted" and run["spec"]["axes"] == stopped["api"]["spec"]["axes"]


def test_a_bad_tracking_form_shows_the_backend_error_next_to_the_field(console):
    with console.page() as page:
        console.goto(page, "launch/tracking", "tracking")
        page.select_option("#stage", STAGE)
        page.select_option("#controller-type", "pid")
        page.select_option("#model-x", "")
        page.fill("#initial-offset", "a lot")
        page.click("#launch-tracking")
        expect(page.locator(".error.visible")).to_contain_text("422")
        slot = page.locator("#initial-offset + small + .field-error, #initial-offset ~ .field-error")
        expect(slot.first).to_contain_text("initial_offset_um")
        expect(page.locator("#initial-offset")).to_have_class("invalid")
        assert Path(page.url).name == "tracking"  # nothing was started
        console.screenshot(page, "tracking-form-error")
