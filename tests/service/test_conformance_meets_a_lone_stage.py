"""An outside vendor's stage, alone on a host (no piezolab stack running), configured exactly
as docs/stage-protocol.md §1 says (peer, listen on an ephemeral loopback port, connect to the
well-known port), meets the conformance suite: the suite's session listens on the well-known
port when it is free. Here the vendor's stage is the project's StageService on a session
opened from that JSON5 configuration, and the suite runs in its own pytest process with the
project's venv (§18)."""

import json
import os
import subprocess
import sys
from pathlib import Path

import zenoh

from services.bus.auth import ROLES, user_of
from services.bus.certs import role_certificate
from services.launch import free_port
from services.settings import Settings
from services.stage.driver import SimulatedStageDriver
from services.stage.service import StageService

REPO = Path(__file__).resolve().parents[2]
PROTOCOL = REPO / "docs" / "stage-protocol.md"


PASSWORD = "lone-stage-test-secret"


def _vendor_config(port: int, secret_file: Path, data_dir: Path) -> zenoh.Config:
    """§1's "same host as the rest of the stack" configuration, with the test's well-known port,
    the bus credentials in a secret file of the test's own (§1: "Bus credentials") and the
    stack's role certificates in the test's data directory (§1: "Role certificate")."""
    text = PROTOCOL.read_text()
    start = text.index("// same host as the rest of the stack")
    block = text[start:text.index("// another host, through a router")]
    block = block.split("\n", 1)[1].replace("7447", str(port))
    block = block.replace("<password>", PASSWORD).replace("/path/to/var/bus-secret", str(secret_file))
    block = block.replace("/path/to/var", str(data_dir))
    config = zenoh.Config.from_json5(block)
    assert json.loads(config.get_json("listen/endpoints")) == ["tls/127.0.0.1:0"]  # not the well-known port
    return config


def test_the_suite_finds_a_stage_that_only_connects_to_the_well_known_port(tmp_path):
    port = free_port()
    secret_file = tmp_path / "bus-secret"
    # the stack's file as bus_secret writes it: every role's user with that one password
    secret_file.write_text("".join(f"{user_of(role)}:{PASSWORD}\n" for role in ROLES))
    secret_file.chmod(0o600)
    data_dir = tmp_path / "var"  # the stack's: the suite's settings generate the role certificates there
    role_certificate(Settings(data_dir=data_dir), "stage")
    session = zenoh.open(_vendor_config(port, secret_file, data_dir))
    service = StageService(session, "lone1", SimulatedStageDriver("xt-stage", seed=0), max_samples=200_000)
    try:
        env = {key: value for key, value in os.environ.items() if not key.startswith("PIEZOLAB_")}
        env["PIEZOLAB_BUS_SECRET"] = PASSWORD  # the suite presents the stack's credentials (§18)
        env["PIEZOLAB_DATA_DIR"] = str(data_dir)  # and its role certificates
        done = subprocess.run(
            [sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider",
             "tests/conformance/test_stage_discovery.py", "--stage", "lone1", "--zenoh-port", str(port)],
            cwd=REPO, env=env, capture_output=True, text=True, timeout=300)
    finally:
        service.close()
        session.close()
    assert done.returncode == 0, done.stdout[-3000:] + done.stderr[-2000:]
    assert "7 passed" in done.stdout, done.stdout[-2000:]
