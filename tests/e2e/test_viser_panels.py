"""The viser panels end to end: ``piezolab up`` on free ports; headless Chromium (Debian's
``chromium``, driven by Playwright) opens the panel, edits the design and presses its launch
button, and the run it queued is visible through ``GET /api/runs``. A second client, reading
viser's websocket protocol, watches the 3D view receive the run's samples.
"""

import shutil
import time
from pathlib import Path

import numpy as np
import pytest
from playwright.sync_api import sync_playwright

from viser_client import HeadlessViserClient
from backend.panels.signal_panel import LAUNCH_LABEL, STAGE_LABEL, TYPE_LABEL
from stack.launch import free_port, start_service, stop_process
from stack.settings import Settings
from rest_client import request

STAGE = "xtv"
TERMINAL = {"succeeded", "failed", "aborted", "interrupted"}
SCREENSHOTS = Path(__file__).resolve().parents[2] / "var" / "screenshots"
# Software WebGL: the 3D scene renders without a GPU (viser shows a notice saying so).
CHROMIUM_ARGS = ["--no-sandbox", "--use-gl=angle", "--use-angle=swiftshader", "--enable-unsafe-swiftshader"]
UI_TIMEOUT_MS = 60_000


def _call(base, method, path, body=None):
    return request(base, method, path, body)[:2]


def _until(condition, timeout_s, what):
    deadline = time.monotonic() + timeout_s
    while True:  # polling the REST API, as a script would
        value = condition()
        if value:
            return value
        if time.monotonic() > deadline:
            raise AssertionError(f"no {what} within {timeout_s} s")
        time.sleep(0.2)


@pytest.fixture(scope="module")
def stack(tmp_path_factory):
    settings = Settings(zenoh_port=free_port(), http_port=free_port(), viser_port=free_port(),
                        data_dir=tmp_path_factory.mktemp("var"), stage_id=STAGE)
    up = start_service("up", settings, ready_line="piezolab is up", timeout_s=180.0)
    base = f"http://127.0.0.1:{settings.http_port}"
    try:
        _until(lambda: any(s["id"] == STAGE for s in _call(base, "GET", "/api/stages")[1]["data"]), 30.0,
               f"stage {STAGE} on the bus")
        yield settings, base
    finally:
        stop_process(up, timeout_s=30.0)


@pytest.fixture
def panel(stack):
    settings, _ = stack
    client = HeadlessViserClient(f"http://127.0.0.1:{settings.viser_port}/")
    try:
        client.wait_for(lambda c: c.find(LAUNCH_LABEL), what="the panel's launch button")
        yield client
    finally:
        client.close()


@pytest.fixture(scope="module")
def chromium():
    executable = shutil.which("chromium")
    assert executable, "Debian's chromium is needed (make test installs it)"
    with sync_playwright() as playwright:
        browser = playwright.chromium.launch(executable_path=executable, args=CHROMIUM_ARGS)
        try:
            yield browser
        finally:
            browser.close()


def test_the_panel_launch_queues_the_designed_identification_run_and_the_3d_view_follows_it(stack, panel, chromium):
    settings, base = stack
    watcher = panel
    page = chromium.new_page(viewport={"width": 1400, "height": 900})
    page.set_default_timeout(UI_TIMEOUT_MS)
    page.goto(f"http://127.0.0.1:{settings.viser_port}/")
    launch = page.get_by_role("button", name="Launch run")
    launch.wait_for()
    assert page.get_by_role("combobox", name=STAGE_LABEL, exact=True).input_value() == STAGE
    assert page.get_by_role("combobox", name=TYPE_LABEL, exact=True).input_value() == "degenerated"
    # A design of our own, so the queued run's spec can only have come from the panel.
    page.get_by_label("n_samples (samples)", exact=True).fill("900")
    page.get_by_label("m_A (V/sample)", exact=True).fill("0.009")
    page.get_by_text("Preview: 900 samples").wait_for()
    _, before = _call(base, "GET", "/api/runs")

    launch.click()
    status = page.get_by_text("Queued identification run")
    status.wait_for()
    SCREENSHOTS.mkdir(parents=True, exist_ok=True)
    page.screenshot(path=str(SCREENSHOTS / "viser-panels.png"))
    run_id = status.locator("code").first.inner_text()

    code, listing = _call(base, "GET", f"/api/runs?stage={STAGE}&kind=identification")
    assert code == 200 and listing["count"] == before["count"] + 1
    run = next(r for r in listing["data"] if r["id"] == run_id)
    degenerate = run["spec"]["axes"]["x"]["signals"]["degenerate"]
    assert degenerate["type"] == "degenerated"
    assert degenerate["params"]["n_samples"] == 900 and degenerate["params"]["m_A"] == pytest.approx(0.009)

    # The 3D view: the platform moves to measured positions streamed from the run.
    def moved(c):
        position = c.scene["/stage/platform"]["position"]
        segments = np.asarray(c.scene["/stage/measured"]["props"]["points"]).reshape(-1, 2, 3)
        return position is not None and len(segments) > 10 and position
    position = watcher.wait_for(moved, timeout_s=120.0, what="the platform moving with the run's samples")
    assert 0.0 <= position[0] <= 5.0  # within the 0–50 µm stroke, at 10 µm per scene unit
    assert abs(position[1]) < 0.5  # only X is driven: Y sees the noise (and any coupling), far below 5 µm
    page.screenshot(path=str(SCREENSHOTS / "viser-panels-running.png"))
    page.close()

    # Done looking: abort it (whether it is still recording or identifying).
    code, _ = _call(base, "POST", f"/api/runs/{run_id}/abort")
    final = _until(lambda: (r := _call(base, "GET", f"/api/runs/{run_id}")[1])["status"] in TERMINAL and r, 120.0,
                   "the end of the aborted run")
    assert code in (200, 409) and final["status"] in TERMINAL


def test_a_bad_value_in_the_panel_is_not_launched(stack, panel):
    _, base = stack
    client = panel
    client.set_value(client.find(TYPE_LABEL), "swept_sine")
    client.wait_for(lambda c: c.find("f_m (Hz)"), what="the sweep's controls")
    client.set_value(client.find("f_m (Hz)"), 16000.0)  # above fs/2 = 15 kHz
    message = client.wait_for(lambda c: next((e["props"]["_markdown"] for e in c.elements("GuiMarkdownMessage")
                                              if "Invalid signal" in e["props"]["_markdown"]), None),
                              what="the validation message")
    assert "**f_m**" in message
    _, before = _call(base, "GET", "/api/runs")
    client.click(client.find(LAUNCH_LABEL))
    assert "invalid" in client.wait_for(lambda c: next((e["props"]["_markdown"] for e in c.elements("GuiMarkdownMessage")
                                                        if e["props"]["_markdown"].startswith("Nothing launched")), None),
                                        what="the refusal")
    assert _call(base, "GET", "/api/runs")[1]["count"] == before["count"]
