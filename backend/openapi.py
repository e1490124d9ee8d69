"""The backend's OpenAPI document, written where the console's build reads it.

    python -m backend.openapi            # writes frontend/openapi.json
    python -m backend.openapi --check    # exit 1 if frontend/openapi.json differs from the app's

The console's TypeScript types are generated from that file at build time
(``npm run generate``: openapi-typescript → ``frontend/src/generated/api.d.ts``), so the
console is type-checked against the replies the backend declares; both files are checked in,
and tests/unit/test_console_types.py fails when either drifts from the backend.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path
from types import SimpleNamespace
from typing import cast

from backend import __version__
from backend.app import create_app
from backend.config import BackendSettings

SCHEMA_FILE = Path(__file__).resolve().parents[1] / "frontend" / "openapi.json"

# The app is built for its document only, never served: no lifespan runs (no bus, no store, no
# panels), so of the settings it reads only what create_app reads while building, the request
# guard's. The document depends on none of them; the token is given, so none is generated into a
# data directory. (The stack's settings, stack/settings.py, are above the backend.)
_UNSERVED = SimpleNamespace(bind="127.0.0.1", http_port=0, allowed_hosts=[], api_auth="auto",
                            api_token="unserved-document-only")


def document() -> str:
    """The OpenAPI JSON, stable (sorted keys, the version left out: it changes with every commit)."""
    schema = create_app(cast(BackendSettings, _UNSERVED)).openapi()
    schema = {**schema, "info": {key: value for key, value in schema["info"].items() if key != "version"}}
    assert __version__  # the version is in the served document, not in the checked-in one
    return json.dumps(schema, indent=1, sort_keys=True, ensure_ascii=False) + "\n"


def main(argv: list[str]) -> int:
    text = document()
    if "--check" in argv:
        if not SCHEMA_FILE.exists() or SCHEMA_FILE.read_text() != text:
            print(f"{SCHEMA_FILE} differs from the backend's OpenAPI: run `python -m backend.openapi`", file=sys.stderr)
            return 1
        return 0
    SCHEMA_FILE.write_text(text)
    print(f"wrote {SCHEMA_FILE}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
