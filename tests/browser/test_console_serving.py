"""backend/routes/console.py: the built console at /, its assets, 404 with the API's error
body for anything else, and a 503 page naming `make setup` when there is no build.

A real uvicorn server on a free loopback port, in a thread of this process, serving an app
with one API route and the console mounted after it (as create_app does).
"""

import json
import threading
import time
import urllib.error
import urllib.request
from contextlib import contextmanager

import pytest
import uvicorn
from fastapi import FastAPI

from backend.errors import install_error_handlers
from backend.routes import console
from stack.launch import free_port


@contextmanager
def serving(dist):
    app = FastAPI()
    install_error_handlers(app)

    @app.get("/api/ping")
    def ping() -> dict:
        return {"pong": True}

    console.mount(app, dist=dist)
    port = free_port()
    server = uvicorn.Server(uvicorn.Config(app, host="127.0.0.1", port=port, log_level="warning"))
    thread = threading.Thread(target=server.run, daemon=True)
    thread.start()
    deadline = time.monotonic() + 20
    while not server.started:
        assert time.monotonic() < deadline and thread.is_alive(), "uvicorn did not start"
        time.sleep(0.05)
    try:
        yield f"http://127.0.0.1:{port}"
    finally:
        server.should_exit = True
        thread.join(timeout=10)


def fetch(url):
    try:
        with urllib.request.urlopen(url, timeout=10) as reply:
            return reply.status, reply.headers.get("content-type", ""), reply.read().decode()
    except urllib.error.HTTPError as error:
        return error.code, error.headers.get("content-type", ""), error.read().decode()


@pytest.fixture
def build(tmp_path):
    dist = tmp_path / "dist"
    dist.mkdir()
    (dist / "index.html").write_text("<!doctype html><title>console</title>")
    (dist / "app.js").write_text("console.log('app');")
    (tmp_path / "secret.txt").write_text("outside the build")
    return dist


def test_the_page_its_assets_and_the_api_beside_them(build):
    with serving(build) as base:
        status, kind, body = fetch(base + "/")
        assert status == 200 and kind.startswith("text/html") and "<title>console</title>" in body
        status, kind, body = fetch(base + "/app.js")
        assert status == 200 and "javascript" in kind and body == "console.log('app');"
        assert fetch(base + "/api/ping")[0] == 200  # the API is not shadowed


@pytest.mark.parametrize("path", ["/nothing.js", "/..%2Fsecret.txt", "/.hidden", "/api/unknown"])
def test_what_is_not_in_the_build_is_a_404_with_the_error_body(build, path):
    (build / ".hidden").write_text("dot files are not served")
    with serving(build) as base:
        status, kind, body = fetch(base + path)
    assert status == 404 and kind == "application/json"
    assert json.loads(body)["error"]["code"] == "not_found"


def test_without_a_build_the_console_says_to_run_make_setup(tmp_path):
    with serving(tmp_path / "missing") as base:
        for path in ("/", "/app.js"):
            status, kind, body = fetch(base + path)
            assert status == 503 and kind.startswith("text/html")
            assert "make setup" in body
        assert fetch(base + "/api/ping")[0] == 200  # the API works without the console
