"""Browser tests: Debian's chromium, headless, driven by Playwright, against the real stack
(``piezolab up`` on free loopback ports, stopped after the module).

pip's playwright package brings the driver but no browser; the browser is
/usr/bin/chromium (``make test`` installs Debian's package when it is missing). Every
page's screenshot goes to var/screenshots/<page>.png.
"""

from __future__ import annotations

import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import pytest
from playwright.sync_api import Browser, Page, sync_playwright

from stack.launch import free_port, start_service, stop_process
from stack.settings import Settings
from rest_client import request

REPO = Path(__file__).resolve().parents[2]
CHROMIUM = Path("/usr/bin/chromium")
SCREENSHOTS = REPO / "var" / "screenshots"
CHROMIUM_ARGS = ["--no-sandbox", "--disable-gpu", "--disable-dev-shm-usage", "--disable-background-networking"]
STAGE = "xt1"


class Stack:
    """A running ``piezolab up``: its base URL and a small JSON client for checks beside the UI."""

    def __init__(self, base: str, settings: Settings) -> None:
        self.base, self.settings = base, settings

    def call(self, method: str, path: str, body=None):
        return request(self.base, method, path, body)[:2]

    def get(self, path: str):
        status, body = self.call("GET", path)
        assert status == 200, (path, status, body)
        return body


def _wait_for_stage(stack: Stack, timeout_s: float = 30.0) -> None:
    deadline = time.monotonic() + timeout_s
    while True:  # gossip needs a moment to join the backend to the stage
        status, body = stack.call("GET", "/api/stages")
        if status == 200 and any(stage["id"] == STAGE for stage in body["data"]):
            return
        assert time.monotonic() < deadline, f"stage {STAGE} never showed up in /api/stages: {body}"
        time.sleep(0.2)


@pytest.fixture(scope="module")
def stack(tmp_path_factory) -> Iterator[Stack]:
    assert (REPO / "frontend" / "dist" / "index.html").is_file(), "the console is not built: run `make setup`"
    settings = Settings(data_dir=tmp_path_factory.mktemp("var"), http_port=free_port(), viser_port=free_port(),
                        zenoh_port=free_port(), stage_id=STAGE)
    process = start_service("up", settings, ready_line="Ctrl-C stops the stack", timeout_s=300)
    try:
        stack = Stack(f"http://127.0.0.1:{settings.http_port}", settings)
        _wait_for_stage(stack)
        yield stack
    finally:
        stop_process(process)


@pytest.fixture(scope="module")
def browser() -> Iterator[Browser]:
    assert CHROMIUM.is_file(), f"{CHROMIUM} is missing: `make test` installs Debian's chromium (apt-get install chromium)"
    with sync_playwright() as playwright:
        browser = playwright.chromium.launch(executable_path=str(CHROMIUM), headless=True, args=CHROMIUM_ARGS)
        try:
            yield browser
        finally:
            browser.close()


@contextmanager
def console_page(browser: Browser, stack: Stack) -> Iterator[Page]:
    """A fresh page (own context: own localStorage) on the console; a JavaScript error on it fails."""
    context = browser.new_context(viewport={"width": 1400, "height": 1000}, accept_downloads=True, base_url=stack.base)
    page = context.new_page()
    errors: list[str] = []
    page.on("pageerror", lambda error: errors.append(str(error)))
    page.on("dialog", lambda dialog: dialog.accept())  # the abort confirmation: the person says yes
    page.set_default_timeout(30_000)
    try:
        yield page
    finally:
        context.close()
    assert errors == [], f"JavaScript errors on the page: {errors}"


@pytest.fixture
def page(browser: Browser, stack: Stack) -> Iterator[Page]:
    with console_page(browser, stack) as page:
        yield page


def save_screenshot(page: Page, name: str) -> Path:
    """The whole page as var/screenshots/<name>.png (docs/screenshots has copies for the README)."""
    SCREENSHOTS.mkdir(parents=True, exist_ok=True)
    path = SCREENSHOTS / f"{name}.png"
    page.screenshot(path=str(path), full_page=True)
    return path


def open_route(page: Page, route: str, name: str) -> None:
    """Open ``#/<route>`` and wait until that page has rendered (main.ts sets data-ready)."""
    page.goto(f"/#/{route}")
    page.wait_for_selector(f"#page[data-ready='{name}']")


@pytest.fixture
def screenshot(page: Page):
    return lambda name: save_screenshot(page, name)


@pytest.fixture
def goto(page: Page):
    return lambda route, name: open_route(page, route, name)


class Console:
    """For module fixtures that drive the console outside one test: pages, routes, screenshots."""

    def __init__(self, browser: Browser, stack: Stack) -> None:
        self.browser, self.stack = browser, stack

    def page(self):
        return console_page(self.browser, self.stack)

    goto = staticmethod(open_route)
    screenshot = staticmethod(save_screenshot)


@pytest.fixture(scope="module")
def console(browser: Browser, stack: Stack) -> Console:
    return Console(browser, stack)
