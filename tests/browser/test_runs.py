"""Runs from the browser, on the real stack: the operator's path with two axes — identify x
and y from the forms, track x and y with each axis' own model (a model of the other axis is
offered only on request, and then with a warning), their live plots receiving data, success
and metrics, the models page with its named records, the log download, re-run and abort
(with its confirmation) and the stop button.

The module fixtures do what a person does (fill a form, press start, watch) and record
what the page showed; the tests check it. The runs are played on the simulated xt-stage.
"""

import json
import re
import time
from pathlib import Path

import pytest
from mcap.reader import make_reader
from playwright.sync_api import Page, expect

from piezolab.identify.registry import FAMILY_NAMES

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
        # The plots redraw from the log once the run has ended (data-mode set), and a short
        # record is replayed: read them when that is done, not while the live points still show.
        page.wait_for_selector("#run-plots[data-mode]:not([data-replay='playing'])", timeout=60_000)
        seen = {"run": run_id, "status": status, "reason": page.locator("#run-header").inner_text(),
                "metrics": page.locator("#metrics").inner_text(), "models": page.locator("#run-models").inner_text(),
                "position_points": _points(page, "x: position and reference"),
                "command_points": _points(page, "x: command")}
        console.screenshot(page, "run-identification")
    run = console.stack.get(f"/api/runs/{run_id}")
    return {**seen, "api": run}


@pytest.fixture(scope="module")
def identification_y(console, identification):
    """The y axis identified too (its sandwich model only), from the same form."""
    with console.page() as page:
        console.goto(page, "launch/identification", "identification")
        page.select_option("#stage", STAGE)
        page.select_option("#axes", "y")
        for method in ("hammerstein", "pi", "arx"):
            page.uncheck(f"#method-{method}")
        page.fill("#run-name", "browser identification y")
        page.click("#launch-identification")
        run_id = _run_id(page)
        status = _wait_for_status(page, "succeeded", "failed", "aborted", "interrupted")
        seen = {"run": run_id, "status": status, "header": page.locator("#run-header").inner_text(),
                "models": page.locator("#run-models").inner_text()}
    return {**seen, "api": console.stack.get(f"/api/runs/{run_id}")}


@pytest.fixture(scope="module")
def tracking(console, identification, identification_y):
    """A sandwich-IMC tracking run on x and y: the reference designed in the signal designer
    (XT's reference, made long), each axis' own sandwich model — what the form picks itself."""
    assert identification_y["status"] == "succeeded", identification_y["header"]
    sandwich = identification["api"]["models"]["x"]["sandwich"]
    sandwich_y = identification_y["api"]["models"]["y"]["sandwich"]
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
        # Each axis defaults to its own newest sandwich model; the other axis' is not offered.
        defaults = {"x": page.input_value("#model-x"), "y": page.input_value("#model-y")}
        offered_y = page.locator("#model-y option").evaluate_all("options => options.map(o => o.value)")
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
                "error_points": _points(page, "tracking error (reference − measured)"),
                "defaults": defaults, "own": {"x": sandwich, "y": sandwich_y}, "offered_y": offered_y,
                "models_table": page.locator("#run-models").inner_text(), "warnings": page.locator(".warning").count()}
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


def test_the_tracking_form_offers_each_axis_its_own_models_only(tracking):
    assert tracking["defaults"] == tracking["own"]
    assert tracking["own"]["x"] not in tracking["offered_y"]  # the x model is not offered for y
    assert tracking["api"]["models"] == {"x": {"sandwich": tracking["own"]["x"]}, "y": {"sandwich": tracking["own"]["y"]}}
    assert "xt1/x" in tracking["models_table"] and "xt1/y" in tracking["models_table"]
    assert tracking["warnings"] == 0  # nothing foreign was used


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


def test_a_run_with_the_imc_filter_tuned_on_its_model_shows_every_candidate_and_the_choice(console, identification,
                                                                                            tracking):
    model = identification["api"]["models"]["x"]["sandwich"]
    spec = {"kind": "tracking", "stage": STAGE, "name": "browser: filter tuned",
            "axes": {"x": {"controller": {"type": "imc", "model": model, "a_f": "tuned", "reference": "auto"},
                           "reference": {"type": "xt_reference", "params": {"n_samples": 3000}},
                           "initial_offset_um": 3.0}}}
    status, body = console.stack.call("POST", "/api/runs", spec)
    assert status == 201, body
    with console.page() as page:
        console.goto(page, f"runs/{body['id']}", "run")
        assert _wait_for_status(page, "succeeded", "failed", "aborted", "interrupted") == "succeeded"
        table = page.locator("#imc-filter-x")
        expect(table.locator("tbody tr")).to_have_count(7)
        expect(table.locator("tbody tr.chosen")).to_have_count(1)
        chosen = console.stack.get(f"/api/runs/{body['id']}")["metrics"]["x"]["imc_filter"]
        cells = table.locator("tbody tr.chosen td").all_inner_texts()
        assert float(cells[0]) == chosen["a_f"] and int(cells[1]) == chosen["n"] and cells[3] == "chosen"
        console.screenshot(page, "run-imc-filter-tuned")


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
        # The identification run's validation record, one click among its named records
        # (backend/runs/plan.py plays degenerate, sweep, extras, held-out, validation, each from rest).
        page.select_option("#record-run", identification["run"])
        segments = page.locator("#segments [data-segment]").evaluate_all("buttons => buttons.map(b => b.dataset.segment)")
        page.click("#segments [data-segment='validation']")
        validation = page.locator("#validation")
        expect(validation).to_contain_text("sandwich")
        expect(validation).to_contain_text("arx")
        assert _points(page, "measured and simulated") > 0 and _points(page, "error (measured − simulated)") > 0
        rows = {row.locator("td").nth(1).inner_text(): row.locator("td").all_inner_texts()
                for row in validation.locator("tbody tr").all()}
        record_label = page.locator("#validation-record").inner_text()
        sandwich_id = identification["api"]["models"]["x"]["sandwich"]
        sandwich_row = table.locator("tr", has=page.locator(f"input[data-model='{sandwich_id}']")).inner_text()
        page.locator(f"[data-procedure='{sandwich_id}'] summary").click()
        procedure = page.locator(f"[data-procedure='{sandwich_id}']").inner_text()
        page.locator(f"[data-families='{sandwich_id}'] summary").click()
        families = page.locator(f"[data-families='{sandwich_id}']").inner_text()
        # Filtered to axis y: the x models leave the table.
        page.select_option("#models-axis", "y")
        x_rows_on_y = table.locator(f"input[data-model='{sandwich_id}']").count() if table.count() else 0
        console.screenshot(page, "models")
    assert segments[:2] == ["degenerate", "sweep"] and "validation" in segments and "heldout" in segments
    start, end = identification["api"]["records"]["x"]["validation"]
    assert end - start == VALIDATION_SAMPLES and f"samples {start}…{end}" in record_label
    # Where the model comes from, and the family auto chose (from its provenance, shown as written).
    family = console.stack.get(f"/api/models/{sandwich_id}")["family"]
    assert family in sandwich_row and STAGE in sandwich_row and identification["run"] in sandwich_row
    assert "family" in procedure and "records" in procedure
    assert f"{family} chosen" in families and all(name in families for name in FAMILY_NAMES)
    assert x_rows_on_y == 0
    # The page's figures on that record are the backend's own validation figures (XT Fig. 7).
    for method, cells in rows.items():
        backend = identification["api"]["metrics"]["x"][method]
        assert float(cells[3]) == pytest.approx(backend["max_err_um"], rel=1e-3, abs=1e-6), method
        assert float(cells[5]) == pytest.approx(backend["fit_pct"], rel=1e-3), method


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


def test_a_bad_tracking_form_shows_the_backend_error_next_to_the_field_and_cannot_be_sent(console):
    with console.page() as page:
        console.goto(page, "launch/tracking", "tracking")
        page.select_option("#stage", STAGE)
        page.select_option("#controller-type", "pid")
        page.select_option("#model-x", "")
        page.fill("#controller-params", '{"kp": 0.39, "ki": 0.12, "kd": 0.31}')
        expect(page.locator("#launch-tracking")).to_be_enabled()  # the backend checked it: valid
        page.fill("#initial-offset", "a lot")
        # Checked by the backend as it is typed (POST /api/runs/check): its 422 next to the field.
        expect(page.locator(".error.visible")).to_contain_text("422")
        slot = page.locator("#initial-offset + small + .field-error, #initial-offset ~ .field-error")
        expect(slot.first).to_contain_text("initial_offset_um")
        expect(page.locator("#initial-offset")).to_have_class("invalid")
        expect(page.locator("#launch-tracking")).to_be_disabled()
        console.screenshot(page, "tracking-form-error")
        page.fill("#initial-offset", "3")
        expect(page.locator("#launch-tracking")).to_be_enabled()
        expect(page.locator("#initial-offset")).not_to_have_class("invalid")
        assert Path(page.url).name == "tracking"  # nothing was started


def test_the_identification_form_stays_off_while_invalid_and_offers_the_registry(console):
    with console.page() as page:
        console.goto(page, "launch/identification", "identification")
        page.select_option("#stage", STAGE)
        expect(page.locator("#launch-identification")).to_be_enabled()
        methods = page.locator("[id^='method-']").evaluate_all("boxes => boxes.map(b => [b.id.slice(7), b.checked])")
        families = page.locator("#family option").evaluate_all("options => options.map(o => o.value)")
        axes = page.locator("#axes option").evaluate_all("options => options.map(o => o.value)")
        for method, _ in methods:
            page.uncheck(f"#method-{method}")
        expect(page.locator("#launch-identification")).to_be_disabled()
        expect(page.locator("[data-fields='methods'] ~ .field-error")).to_contain_text("methods")
        page.check("#method-arx")
        expect(page.locator("#launch-identification")).to_be_enabled()
    registry = console.stack.get("/api/registry")
    assert methods == [[m["name"], m["default"]] for m in registry["methods"]]
    assert ["second_order", False] in methods  # offered, not ticked by default
    assert families == registry["families"] and families[0] == "auto"
    assert axes == ["x", "y", "xy"]


def test_on_a_cc_stage_the_forms_offer_its_axis_and_no_model_of_another_stage(console, identification):
    with console.page() as page:
        console.goto(page, "launch/tracking", "tracking")
        page.select_option("#stage", "cc1")
        axes = page.locator("#axes option").evaluate_all("options => options.map(o => o.value)")
        page.select_option("#controller-type", "compound")
        offered = page.locator("#model-x option").evaluate_all("options => options.map(o => o.value)")
        hidden_y = page.locator("[data-model-axis='y']").get_attribute("class") or ""
        page.check("#allow-foreign")
        with_foreign = page.locator("#model-x option").evaluate_all("options => options.map(o => o.value)")
    assert axes == ["x"] and "hidden" in hidden_y
    xt_models = set(identification["api"]["models"]["x"].values())
    assert not xt_models & set(offered)  # xt1's models are not offered on cc1
    assert not xt_models & set(with_foreign)  # …nor when foreign ones are: a compound needs a second_order model


def test_a_model_of_the_other_axis_needs_the_box_warns_and_the_run_says_so(console, identification, identification_y):
    sandwich_x = identification["api"]["models"]["x"]["sandwich"]
    with console.page() as page:
        console.goto(page, "launch/tracking", "tracking")
        page.select_option("#stage", STAGE)
        page.select_option("#axes", "y")
        page.select_option("#controller-type", "imc")
        assert sandwich_x not in page.locator("#model-y option").evaluate_all("o => o.map(x => x.value)")
        expect(page.locator("#model-warning-y")).to_be_hidden()
        page.check("#allow-foreign")
        page.select_option("#model-y", sandwich_x)
        warning = page.locator("#model-warning-y")
        expect(warning).to_be_visible()
        expect(warning).to_contain_text("xt1/x")
        page.fill("#run-name", "browser: foreign model on y")
        page.click("#launch-tracking")  # the paper's 5000-sample reference: 0.17 s, replayed at the end
        run_id = _run_id(page)
        _wait_for_status(page, "succeeded", "failed", "aborted", "interrupted")
        expect(page.locator(f"#run-results .warning[data-foreign='{sandwich_x}']")).to_be_visible()
        page.wait_for_selector("#run-plots[data-replay='done']", timeout=60_000)
        expect(page.locator("#replay")).to_be_visible()
        console.screenshot(page, "run-foreign-model")
    run = console.stack.get(f"/api/runs/{run_id}")
    assert run["status"] == "succeeded", run["reason"]
    assert run["spec"]["allow_foreign_model"] is True and run["models"] == {"y": {"sandwich": sandwich_x}}


def test_the_header_reads_the_stage_position_between_runs(console):
    with console.page() as page:
        console.goto(page, "runs", "runs")
        page.select_option("#current-stage", STAGE)
        page.wait_for_function("() => (document.querySelector('#stage-position')?.dataset.axes || '') === 'x,y'",
                               timeout=60_000)
        text = page.locator("#stage-position").inner_text()
    assert text.startswith("x ") and " · y " in text and text.endswith("µm")


def test_a_late_answer_to_abort_does_not_bring_an_ended_run_back(console, stack):
    """The abort's answer is held until the run has ended (as a slow network or a busy backend
    would): the view must keep the end the run's events showed, not the answer's "running"."""
    status, run = stack.call("POST", "/api/runs", {"kind": "identification", "stage": STAGE, "axes": {"x": {}},
                                                    "name": "browser: aborted, answer late"})
    assert status == 201, run

    def hold_until_ended(route):
        answer = route.fetch()  # the abort reaches the backend now; the page hears of it later
        for _ in range(600):
            if stack.get(f"/api/runs/{run['id']}")["status"] == "aborted":
                break
            time.sleep(0.05)
        time.sleep(1.0)  # and the end's event has reached the page
        route.fulfill(response=answer)

    with console.page() as page:
        page.route(f"**/api/runs/{run['id']}/abort", hold_until_ended)
        console.goto(page, f"runs/{run['id']}", "run")
        badge = page.locator("#run-header .badge")
        expect(badge).to_have_attribute("data-status", re.compile("queued|running"))
        with page.expect_response(f"**/api/runs/{run['id']}/abort") as answer:
            page.click("#run-header [data-action='abort']")
        assert answer.value.ok
        page.evaluate("() => new Promise((done) => setTimeout(done, 0))")  # the answer's handler has run
        expect(badge).to_have_attribute("data-status", "aborted")
    assert stack.get(f"/api/runs/{run['id']}")["status"] == "aborted"
