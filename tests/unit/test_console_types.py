"""The console's types come from the backend's OpenAPI document, not from hand-kept copies:
frontend/openapi.json is the app's document, src/generated/api.d.ts is what openapi-typescript
makes of it, and the console type-checks against it (a field the backend renames breaks the
build where the console reads it). Regenerate with
``python -m backend.openapi && (cd frontend && npm run build)``."""

import shutil
import subprocess
import sys
from pathlib import Path

from backend.openapi import SCHEMA_FILE, document

FRONTEND = Path(__file__).resolve().parents[2] / "frontend"
GENERATED = FRONTEND / "src" / "generated" / "api.d.ts"


def _npx(*args: str, cwd: Path = FRONTEND) -> subprocess.CompletedProcess:
    npx = shutil.which("npx")
    assert npx, "npx is not on PATH (the console build needs node and npm)"
    assert (FRONTEND / "node_modules" / "openapi-typescript").is_dir(), "frontend/node_modules is missing: run `make setup`"
    return subprocess.run([npx, "--no-install", *args], cwd=cwd, capture_output=True, text=True, timeout=300)


def test_the_checked_in_openapi_document_is_the_backends():
    assert SCHEMA_FILE.read_text() == document(), "frontend/openapi.json drifted: run `python -m backend.openapi`"
    done = subprocess.run([sys.executable, "-m", "backend.openapi", "--check"], capture_output=True, text=True)
    assert done.returncode == 0, done.stderr


def test_the_generated_types_are_what_openapi_typescript_makes_of_it(tmp_path):
    out = tmp_path / "api.d.ts"
    done = _npx("openapi-typescript", str(SCHEMA_FILE), "-o", str(out))
    assert done.returncode == 0, done.stderr
    assert GENERATED.read_text() == out.read_text(), "src/generated/api.d.ts drifted: run `npm run generate` in frontend/"


def test_the_console_type_checks_against_the_generated_types():
    done = _npx("tsc", "--noEmit")
    assert done.returncode == 0, done.stdout[-3000:] + done.stderr[-2000:]
