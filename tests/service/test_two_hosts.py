"""Several hosts, for real: a router-and-backend host and a stage host, each a network namespace (issue 13).

The test builds two network namespaces of its own joined by a veth pair with addresses
inside them. Host A runs ``piezolab router`` (TLS with a certificate for A's address, the
bus credentials, the role rules of services/bus/access.py) and the backend, control and
ident services as its clients; host B runs a stage as a client of A's router, with only
the stage role's credentials copied over (not the whole bus-secret). From host A a
tracking run goes through REST to the stage on host B and succeeds.

Then each attack fails, on either host: no credentials, a wrong password, plain TCP
instead of TLS, a CA that did not sign the router's certificate; and the stage host's own
credentials cannot reach the control service (only the backend submits jobs).

Needs root (network namespaces), ``ip`` and ``openssl``: this machine and CI run as root.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

import pytest

from services.bus.auth import SECRET_FILE, bus_credentials, user_of
from stack.launch import settings_env, start_service, stop_process
from stack.settings import Settings

pytestmark = pytest.mark.service

REPO = Path(__file__).resolve().parents[2]
PROBE = Path(__file__).with_name("bus_probe.py")
PORT = 7447  # each namespace has its own ports: the well-known one is free there


def _sh(*command: str) -> None:
    subprocess.run(command, check=True, capture_output=True, text=True)


def _certificates(folder: Path, router_ip: str) -> dict[str, Path]:
    """A CA, a router certificate for ``router_ip`` signed by it, and a second CA that signed nothing."""
    def ca(name: str) -> None:
        _sh("openssl", "req", "-x509", "-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:prime256v1", "-nodes",
            "-days", "2", "-subj", f"/CN=piezolab test {name}", "-keyout", str(folder / f"{name}.key"),
            "-out", str(folder / f"{name}.pem"))

    ca("ca")
    ca("other-ca")
    extensions = folder / "router.ext"
    extensions.write_text(f"subjectAltName=IP:{router_ip}\nbasicConstraints=CA:FALSE\n"
                          "keyUsage=digitalSignature\nextendedKeyUsage=serverAuth\n")
    _sh("openssl", "req", "-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:prime256v1", "-nodes",
        "-subj", "/CN=piezolab router", "-keyout", str(folder / "router.key"), "-out", str(folder / "router.csr"))
    _sh("openssl", "x509", "-req", "-in", str(folder / "router.csr"), "-CA", str(folder / "ca.pem"),
        "-CAkey", str(folder / "ca.key"), "-CAcreateserial", "-days", "2", "-extfile", str(extensions),
        "-out", str(folder / "router.pem"))
    for key in folder.glob("*.key"):
        key.chmod(0o600)
    return {name: folder / f"{name}.pem" for name in ("ca", "other-ca", "router")} | {"router-key": folder / "router.key"}


@dataclass
class Hosts:
    a: str
    b: str
    ip_a: str
    ip_b: str
    certs: dict[str, Path]
    data_a: Path
    data_b: Path

    def exec_in(self, namespace: str) -> list[str]:
        return ["ip", "netns", "exec", namespace]

    def client(self, data_dir: Path, **changes) -> Settings:
        """Settings of a client of host A's router."""
        values = dict(zenoh_mode="client", zenoh_connect=[f"tls/{self.ip_a}:{PORT}"], zenoh_port=PORT,
                      bus_tls_ca=self.certs["ca"], data_dir=data_dir, extra_stages=[])
        return Settings(**(values | changes))

    def probe(self, namespace: str, settings: Settings, *args: str) -> dict:
        env = settings_env(settings) | {"PYTHONPATH": str(REPO)}
        done = subprocess.run([*self.exec_in(namespace), sys.executable, str(PROBE), *args], env=env, cwd=REPO,
                              capture_output=True, text=True, timeout=240)
        assert done.returncode == 0, done.stderr[-3000:]
        print("PROBE", args, done.stdout.strip().splitlines()[-1])
        return json.loads(done.stdout.strip().splitlines()[-1])


@pytest.fixture(scope="module")
def hosts(tmp_path_factory):
    if os.geteuid() != 0 or not shutil.which("ip") or not shutil.which("openssl"):
        pytest.skip("needs root, ip and openssl to build two network namespaces (CI and this machine have them)")
    tag = os.getpid() % 100_000
    a, b = f"pl{tag}a", f"pl{tag}b"
    octet = 16 + tag % 200
    ip_a, ip_b = f"10.213.{octet}.1", f"10.213.{octet}.2"
    made: list[str] = []
    try:
        for namespace in (a, b):
            _sh("ip", "netns", "add", namespace)
            made.append(namespace)
        _sh("ip", "link", "add", f"{a}v", "type", "veth", "peer", "name", f"{b}v")
        for namespace, address in ((a, ip_a), (b, ip_b)):
            _sh("ip", "link", "set", f"{namespace}v", "netns", namespace)
            _sh("ip", "-n", namespace, "addr", "add", f"{address}/24", "dev", f"{namespace}v")
            _sh("ip", "-n", namespace, "link", "set", f"{namespace}v", "up")
            _sh("ip", "-n", namespace, "link", "set", "lo", "up")
        folder = tmp_path_factory.mktemp("certs")
        data_a, data_b = tmp_path_factory.mktemp("host-a"), tmp_path_factory.mktemp("host-b")
        yield Hosts(a, b, ip_a, ip_b, _certificates(folder, ip_a), data_a, data_b)
    finally:
        for namespace in made:  # deleting a namespace deletes its end of the veth pair, and so the pair
            subprocess.run(["ip", "netns", "del", namespace], capture_output=True)


@pytest.fixture(scope="module")
def stack(hosts):
    """Router, ident, control and backend on host A; the stage on host B with only its role's line."""
    router = Settings(zenoh_mode="router", bind=hosts.ip_a, zenoh_port=PORT, data_dir=hosts.data_a,
                      bus_tls_ca=hosts.certs["ca"], bus_tls_cert=hosts.certs["router"],
                      bus_tls_key=hosts.certs["router-key"], extra_stages=[])
    on_a = hosts.client(hosts.data_a, stage_id="far1", http_port=8600, viser_port=8601)
    on_b = hosts.client(hosts.data_b, stage_id="far1")
    processes = []
    try:
        processes.append(start_service("router", router, ready_line="router ready at tls/", prefix=hosts.exec_in(hosts.a)))
        # The stage host gets the stage role's credentials only: a copied line, not the file.
        user, password, _ = bus_credentials(router, "stage")
        stage_secret = hosts.data_b / SECRET_FILE
        stage_secret.write_text(f"{user}:{password}\n")
        stage_secret.chmod(0o600)
        processes.append(start_service("stage", on_b, ready_line="stage far1 ready", timeout_s=120,
                                       prefix=hosts.exec_in(hosts.b)))
        for role, ready in (("ident", "ident ident1 ready"), ("control", "control control1 ready"),
                            ("backend", "backend ready")):
            processes.append(start_service(role, on_a, ready_line=ready, timeout_s=120, prefix=hosts.exec_in(hosts.a)))
        yield on_a, on_b
    finally:
        for process in reversed(processes):
            stop_process(process)


def test_a_tracking_run_from_the_backend_host_on_the_stage_host(hosts, stack):
    on_a, _ = stack
    spec = {"kind": "tracking", "stage": "far1", "placement": "colocated",
            "axes": {"x": {"controller": {"type": "pid", "kp": 0.02, "ki": 0.02},
                           "reference": {"type": "xt_reference", "params": {"n_samples": 20_000}}}}}
    state = hosts.probe(hosts.a, on_a, "run", f"http://127.0.0.1:{on_a.http_port}", json.dumps(spec))
    assert state["status"] == "succeeded", state
    # The stage host holds the stage's line alone: it cannot even present another role.
    assert (hosts.data_b / SECRET_FILE).read_text().startswith(f"{user_of('stage')}:")
    assert (hosts.data_b / SECRET_FILE).read_text().count("\n") == 1


def test_the_stack_own_tool_sees_the_far_stage(hosts, stack):
    on_a, _ = stack
    seen = hosts.probe(hosts.a, on_a, "bus", "backend", "far1")
    assert seen["stages"] == ["far1"] and seen["info"] == "far1" and seen["control_answered"] is True, seen


def _outsiders(hosts: Hosts, data_dir: Path) -> dict[str, Settings]:
    wrong = data_dir / "wrong"
    wrong.mkdir(exist_ok=True)
    return {
        "no credentials": hosts.client(data_dir, stage_id="far1", bus_auth="off"),
        "wrong password": hosts.client(wrong, stage_id="far1", bus_secret="not-the-stack-password-at-all"),
        "plain tcp": hosts.client(data_dir, stage_id="far1", bus_auth="off", bus_tls_ca=None,
                                  zenoh_connect=[f"tcp/{hosts.ip_a}:{PORT}"]),
    }


@pytest.mark.parametrize("host", ["a", "b"])
@pytest.mark.parametrize("outsider", ["no credentials", "wrong password", "plain tcp"])
def test_an_outsider_on_either_host_can_neither_join_nor_command(hosts, stack, tmp_path, host, outsider):
    settings = _outsiders(hosts, tmp_path)[outsider]
    seen = hosts.probe(getattr(hosts, host), settings, "bus", "tool", "far1")
    assert seen["links"] == 0 and seen["stages"] == [] and "info" not in seen and seen["control_answered"] is False, seen


def test_a_forged_router_certificate_is_refused(hosts, stack, tmp_path):
    # Right credentials (the stack's tool line), but the client trusts another CA: the router's
    # certificate does not verify, so no link opens.
    user, password, _ = bus_credentials(Settings(data_dir=hosts.data_a), "tool")
    secret = tmp_path / SECRET_FILE
    secret.write_text(f"{user}:{password}\n")
    settings = hosts.client(tmp_path, stage_id="far1", bus_tls_ca=hosts.certs["other-ca"])
    seen = hosts.probe(hosts.b, settings, "bus", "tool", "far1")
    assert seen["links"] == 0 and seen["stages"] == [], seen


def test_the_stage_host_credentials_cannot_reach_the_control_service(hosts, stack):
    _, on_b = stack
    # The stage's own settings on its own host: it joins (it is the stage), it sees itself, but
    # the router's rules drop its queries (only the backend submits jobs; a stage queries nobody).
    seen = hosts.probe(hosts.b, on_b, "bus", "stage", "far1")
    assert seen["links"] == 1 and seen["control_answered"] is False, seen
    assert "info" not in seen, seen
