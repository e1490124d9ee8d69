"""An outside vendor's stage, alone on a host (no piezolab stack running), configured exactly
as docs/stage-protocol.md §1 says (peer, listen on an ephemeral loopback port, connect to the
well-known port; the stage's line of the stack's bus-secret, the stage's role certificate and
the access rules ``piezolab bus-config --role stage`` prints), passes the whole conformance
suite: the suite's session listens on the well-known port when it is free. Here the vendor's
stage is the project's StageService on a session opened from that JSON5 configuration, and the
suite runs in its own pytest process with the project's venv (§18)."""

import json
import os
import re
import subprocess
import sys
from pathlib import Path

import zenoh

from services.bus.auth import bus_credentials
from services.bus.certs import role_certificate
from services.stage.driver import SimulatedStageDriver
from services.stage.service import StageService
from stack.launch import free_port
from stack.settings import Settings

REPO = Path(__file__).resolve().parents[2]
PROTOCOL = REPO / "docs" / "stage-protocol.md"
PIEZOLAB = Path(sys.executable).with_name("piezolab")


def _vendor_config(port: int, data_dir: Path) -> zenoh.Config:
    """§1's "same host as the rest of the stack" configuration, with the test's well-known port,
    the stage's password from the stack's bus-secret (§1: "Bus credentials"), the stack's role
    certificates (§1: "Role certificate") and the access rules from ``piezolab bus-config``."""
    text = PROTOCOL.read_text()
    start = text.index("// same host as the rest of the stack")
    block = text[start:text.index("// another host, through a router")]
    block = block.split("\n", 1)[1].replace("7447", str(port))
    _, password, secret_file = bus_credentials(Settings(data_dir=data_dir), "stage")
    block = block.replace("<password>", password).replace("/path/to/var", str(data_dir))
    config = zenoh.Config.from_json5(block)
    assert json.loads(config.get_json("listen/endpoints")) == ["tls/127.0.0.1:0"]  # not the well-known port
    assert json.loads(config.get_json("transport/auth/usrpwd/dictionary_file")) == str(secret_file)
    printed = subprocess.run([str(PIEZOLAB), "bus-config", "--role", "stage", "--data-dir", str(data_dir),
                              "--zenoh-port", str(port)], capture_output=True, text=True, check=True,
                             env=_clean_env())
    config.insert_json5("access_control", json.dumps(json.loads(printed.stdout)["access_control"]))
    return config


def _clean_env() -> dict[str, str]:
    return {key: value for key, value in os.environ.items() if not key.startswith("PIEZOLAB_")}


def test_the_suite_passes_a_stage_that_only_connects_to_the_well_known_port(tmp_path):
    port = free_port()
    data_dir = tmp_path / "var"  # the stack's: its bus-secret (one line per role) and role certificates
    role_certificate(Settings(data_dir=data_dir), "stage")
    session = zenoh.open(_vendor_config(port, data_dir))
    service = StageService(session, "lone1", SimulatedStageDriver("xt-stage", seed=0), max_samples=4_000_000)
    try:
        env = _clean_env()
        env["PIEZOLAB_DATA_DIR"] = str(data_dir)  # the suite presents the stack's credentials (§18)
        done = subprocess.run(
            [sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", "tests/conformance",
             "--stage", "lone1", "--zenoh-port", str(port)],
            cwd=REPO, env=env, capture_output=True, text=True, timeout=900)
    finally:
        service.close()
        session.close()
    assert done.returncode == 0, done.stdout[-3000:] + done.stderr[-2000:]
    collected = subprocess.run([sys.executable, "-m", "pytest", "-q", "--collect-only", "-p", "no:cacheprovider",
                                "tests/conformance"], cwd=REPO, env=_clean_env(), capture_output=True, text=True)
    total = int(re.search(r"(\d+) tests? collected", collected.stdout).group(1))
    assert re.search(rf"\b{total} passed\b", done.stdout) and "skipped" not in done.stdout, done.stdout[-2000:]
