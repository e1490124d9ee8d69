"""Signal designer in the browser: the degenerated signal's preview, a validation error
next to the field for a bad value, presets; the stages page and its stop button."""

import re

from playwright.sync_api import expect


def test_degenerated_signal_preview_and_validation_error_for_a_bad_value(page, goto, screenshot):
    goto("signals", "signals")
    page.select_option("#signal-type", "degenerated")
    info = page.locator("#preview-info")
    expect(info).to_have_attribute("data-samples", "700")  # the paper's record: 700 samples
    plot = page.locator(".plot[data-plot='Preview']")
    expect(plot).to_have_attribute("data-points", "700")  # short enough to be drawn whole

    # m_A must exceed 2·m_f (XT eq. 6): 0.005 with m_f = 0.003 is refused, and the backend's
    # message (with the limit, 0.006) appears next to the m_A field.
    page.fill("[data-field='params.m_A']", "0.005")
    message = page.locator("[data-error-for='params.m_A']")
    expect(message).to_contain_text("0.006")
    expect(page.locator("[data-field='params.m_A']")).to_have_class(re.compile("invalid"))
    expect(info).to_contain_text("preview not updated")
    screenshot("signals-validation-error")

    # Valid values clear the message and the preview follows (a shorter, steeper ramp: 7 V).
    page.fill("[data-field='params.m_A']", "0.02")
    page.fill("[data-field='params.n_samples']", "350")
    expect(message).to_be_empty()
    expect(info).to_have_attribute("data-samples", "350")
    expect(plot).to_have_attribute("data-points", "350")
    screenshot("signals")


def test_a_non_number_is_refused_by_the_backend_and_shown(page, goto):
    goto("signals", "signals")
    page.select_option("#signal-type", "sine")
    page.fill("[data-field='params.amplitude']", "lots")
    expect(page.locator("[data-error-for='params.amplitude']")).not_to_be_empty()


def test_a_long_signal_is_decimated_for_display_only(page, goto):
    goto("signals", "signals")
    page.select_option("#signal-type", "xt_reference")
    page.fill("[data-field='params.n_samples']", "300000")
    info = page.locator("#preview-info")
    expect(info).to_have_attribute("data-samples", "300000")  # the signal has every sample
    expect(info).to_contain_text("every 75th sample")  # the backend sent 4000 of them
    points = int(page.locator(".plot[data-plot='Preview']").get_attribute("data-points"))
    assert 0 < points <= 4000


def test_presets_are_saved_and_loaded(page, goto):
    goto("signals", "signals")
    page.select_option("#signal-type", "degenerated")
    page.fill("[data-field='params.m_A']", "0.012")  # 700 samples reach 8.4 V, inside the stage's 10 V
    expect(page.locator("#preview-info")).to_have_attribute("data-params", '{"m_A":0.012}')
    page.fill("#preset-name", "steep ramp")
    page.click("#save-preset")
    expect(page.locator("[data-preset='steep ramp']")).to_be_visible()

    page.reload()
    page.wait_for_selector("#page[data-ready='signals']")
    page.select_option("#signal-type", "sine")
    page.locator("[data-preset='steep ramp'] button.link").click()
    expect(page.locator("#signal-type")).to_have_value("degenerated")
    expect(page.locator("[data-field='params.m_A']")).to_have_value("0.012")


def test_stages_page_shows_the_stage_online_with_its_ranges(page, goto, screenshot):
    goto("stages", "stages")
    table = page.locator("#stages table")
    expect(table).to_contain_text("xt1")
    expect(table).to_contain_text("online")
    expect(table).to_contain_text("x: 0…10 V / 0…50 µm")
    expect(page.locator("[data-stage-safety='xt1']")).to_contain_text("idle")
    expect(page.locator("#stop")).to_be_visible()  # the header's stop button is on every page
    screenshot("stages")


def test_stop_with_nothing_running_says_so(page, goto):
    goto("stages", "stages")
    page.select_option("#current-stage", "xt1")  # `piezolab up` also serves the cc-actuator stage cc1
    page.click("#stop")
    expect(page.locator("#stage-state")).to_contain_text("nothing is running on xt1")


def test_run_on_stage_starts_an_identification_with_the_designed_signal(page, goto, stack):
    goto("signals", "signals")
    page.select_option("#current-stage", "xt1")
    page.select_option("#signal-type", "degenerated")
    page.fill("[data-field='params.m_A']", "0.012")
    expect(page.locator("#preview-info")).to_have_attribute("data-params", '{"m_A":0.012}')
    page.select_option("#signal-role", "degenerate")
    page.select_option("#signal-axes", "x")
    page.click("#run-identification")
    page.wait_for_url("**/#/runs/*")
    page.wait_for_selector("#page[data-ready='run']")
    run_id = page.url.rsplit("/", 1)[-1]
    run = stack.get(f"/api/runs/{run_id}")
    assert run["kind"] == "identification" and run["stage"] == "xt1"
    assert run["spec"]["axes"]["x"]["signals"]["degenerate"] == {"type": "degenerated", "params": {"m_A": 0.012}}
    # Not needed further: abort it from its view (the confirmation is accepted).
    page.click("#run-header [data-action='abort']")
    expect(page.locator("#run-header .badge")).to_have_attribute("data-status", "aborted", timeout=60_000)
