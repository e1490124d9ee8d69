"""The browser console at ``/``: the files ``make setup`` builds into ``frontend/dist``.

``/`` is the console's page and ``/<file>`` its assets (the build is flat: app.js,
app-style.css, their source maps). The API stays under ``/api``; a file that is not in
the build is a 404 with the API's error body. Without a build, every console URL answers
503 with a page that says how to build it, so the API still works.
"""

from __future__ import annotations

from pathlib import Path

from fastapi import FastAPI
from fastapi.responses import FileResponse, HTMLResponse

from backend.errors import NotFound

DIST = Path(__file__).resolve().parents[2] / "frontend" / "dist"

MISSING_BUILD = """<!doctype html>
<html lang="en"><head><meta charset="utf-8"><title>piezolab: console not built</title></head>
<body style="font-family: system-ui, sans-serif; max-width: 40em; margin: 3em auto">
<h1>The console is not built</h1>
<p>This backend serves the browser console from <code>{dist}</code>, which has no
<code>index.html</code>. Build it from the repository root with</p>
<pre>make setup</pre>
<p>(it runs <code>npm ci</code> and <code>npm run build</code> in <code>frontend/</code>), then reload.
The REST API works without it: <a href="/api/docs">/api/docs</a>.</p>
</body></html>
"""


def mount(app: FastAPI, dist: Path = DIST) -> None:
    """Serve the console built in ``dist`` at ``/`` (call after the API routers)."""

    def missing() -> HTMLResponse:
        return HTMLResponse(MISSING_BUILD.format(dist=dist), status_code=503)

    @app.get("/", include_in_schema=False, response_model=None)
    def console_page() -> FileResponse | HTMLResponse:
        index = dist / "index.html"
        if not index.is_file():
            return missing()
        # The page names its assets without hashes: ask the browser to check for a new build.
        return FileResponse(index, headers={"Cache-Control": "no-cache"})

    @app.get("/{name}", include_in_schema=False, response_model=None)
    def console_asset(name: str) -> FileResponse | HTMLResponse:
        if not (dist / "index.html").is_file():
            return missing()
        # Only files directly in the build: a name is one path segment, never "..".
        path = dist / name
        if name.startswith(".") or not path.is_file():
            raise NotFound(f"no console file {name!r} (the API is under /api)")
        return FileResponse(path, headers={"Cache-Control": "no-cache"})
