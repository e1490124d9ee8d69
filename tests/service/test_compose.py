"""docker-compose.yml against the code: no Docker engine runs here, so check what can be checked."""

from pathlib import Path

import yaml

from cli.main import build_parser
from stack.settings import Settings

ROOT = Path(__file__).resolve().parents[2]


def _subcommands() -> set[str]:
    parser = build_parser()
    action = next(a for a in parser._actions if a.dest == "command")
    return set(action.choices)


def _compose() -> dict:
    return yaml.safe_load((ROOT / "docker-compose.yml").read_text())


def test_every_command_is_a_real_piezolab_subcommand():
    subcommands = _subcommands()
    services = _compose()["services"]
    assert services, "docker-compose.yml defines no service"
    for name, service in services.items():
        command = service["command"]
        assert command[0] == "piezolab", f"{name}: command must run piezolab, got {command}"
        assert command[1] in subcommands, f"{name}: {command[1]!r} is not a piezolab subcommand ({sorted(subcommands)})"
        build_parser().parse_args(command[1:])  # flags too, if any


def test_every_variable_is_a_real_setting_with_a_valid_value():
    fields = set(Settings.model_fields)
    for name, service in _compose()["services"].items():
        environment = service.get("environment", {})
        values = {}
        for variable, value in environment.items():
            assert variable.startswith("PIEZOLAB_"), f"{name}: {variable} is not a piezolab setting"
            field = variable.removeprefix("PIEZOLAB_").lower()
            assert field in fields, f"{name}: {variable} names no setting (known: {sorted(fields)})"
            values[field] = value
        Settings(**{k: (v.split(",") if k == "zenoh_connect" else v) for k, v in values.items()})


def test_services_reach_each_other_through_the_router():
    services = _compose()["services"]
    routers = [name for name, s in services.items() if s["command"][1] == "router"]
    assert len(routers) == 1
    port = services[routers[0]]["environment"]["PIEZOLAB_ZENOH_PORT"]
    for name, service in services.items():
        if name in routers:
            continue
        environment = service["environment"]
        assert environment["PIEZOLAB_ZENOH_MODE"] == "client", name
        # TLS to the router, whose certificate the CA on every client checks (test_two_hosts.py runs this set-up)
        assert environment["PIEZOLAB_ZENOH_CONNECT"] == f"tls/{routers[0]}:{port}", name
        assert environment["PIEZOLAB_BUS_TLS_CA"] == "/certs/ca.pem", name
    router = services[routers[0]]["environment"]
    assert {router.get(f"PIEZOLAB_BUS_TLS_{part}") for part in ("CA", "CERT", "KEY")} == \
        {"/certs/ca.pem", "/certs/router.pem", "/certs/router.key"}
    assert all("./certs:/certs:ro" in service["volumes"] for service in services.values())


def test_the_image_copies_every_package_the_console_script_needs():
    dockerfile = (ROOT / "Dockerfile").read_text()
    for package in ("piezolab", "runlog", "services", "backend", "stack", "benchmarks", "experiments", "cli"):
        assert f"COPY {package} " in dockerfile, package
