"""``piezolab`` command line: one subcommand per process role, plus tools.

    piezolab up        the whole stack on this machine (stage, ident, control services and the backend)
    piezolab stage     serve one stage on the bus
    piezolab ident     serve the identification service (datasets, jobs, models)
    piezolab control   serve the control service (tracking runs on a stage)
    piezolab backend   serve the REST API
    piezolab stages    list the stages on the bus
    piezolab router    a Zenoh router for a stack spread over several hosts
    piezolab bus-config  the Zenoh config of one role on this stack's bus (a vendor stage's start)
    piezolab bench N   run benchmark N (faults, ident, loop, runpage, runs, stage, tracking, zoo), write benchmarks/results/N.json
    piezolab batch F   submit batch spec F (experiments/*.toml) over REST, wait, write its report

Every subcommand takes the settings flags below; each flag has a ``PIEZOLAB_*``
environment variable of the same name (stack/settings.py).
"""

from __future__ import annotations

import argparse
import json
import signal
import sys
import threading
import time
from pathlib import Path

from stack.settings import Settings, load_settings

# flag name -> settings field
_SETTINGS_FLAGS = {
    "--data-dir": "data_dir", "--bind": "bind", "--http-port": "http_port", "--viser-port": "viser_port",
    "--zenoh-port": "zenoh_port", "--zenoh-mode": "zenoh_mode", "--zenoh-connect": "zenoh_connect",
    "--zenoh-config": "zenoh_config", "--stage-id": "stage_id", "--ident-id": "ident_id", "--control-id": "control_id", "--plant": "plant", "--seed": "seed",
    "--watchdog-ms": "watchdog_ms", "--max-samples": "max_samples", "--api-token": "api_token",
    "--extra-stages": "extra_stages", "--api-auth": "api_auth", "--max-upload-bytes": "max_upload_bytes",
    "--allowed-hosts": "allowed_hosts", "--bus-auth": "bus_auth", "--bus-secret": "bus_secret",
    "--bus-tls-ca": "bus_tls_ca", "--bus-tls-cert": "bus_tls_cert", "--bus-tls-key": "bus_tls_key",
    "--standby": "standby",
}


def _add_settings_flags(parser: argparse.ArgumentParser) -> None:
    group = parser.add_argument_group("settings (flag > PIEZOLAB_<NAME> environment variable > default)")
    for flag, field in _SETTINGS_FLAGS.items():
        info = Settings.model_fields[field]
        group.add_argument(flag, dest=field, default=None, metavar=field.upper(),
                           help=f"{info.description} [env PIEZOLAB_{field.upper()}]")


def _settings(args: argparse.Namespace) -> Settings:
    overrides = {field: getattr(args, field, None) for field in _SETTINGS_FLAGS.values()}
    for listed in ("zenoh_connect", "extra_stages", "allowed_hosts"):
        if isinstance(overrides.get(listed), str):
            overrides[listed] = [item.strip() for item in overrides[listed].split(",") if item.strip()]
    try:
        return load_settings(**overrides)
    except ValueError as error:
        raise SystemExit(f"piezolab: invalid settings:\n{error}") from None


def cmd_stage(args: argparse.Namespace) -> int:
    from stack.processes import serve_stage

    return serve_stage(_settings(args), spare=args.spare)


def cmd_ident(args: argparse.Namespace) -> int:
    from stack.processes import serve_ident

    settings = _settings(args)
    return serve_ident(settings, settings.ident_id, spare=args.spare)


def cmd_control(args: argparse.Namespace) -> int:
    from stack.processes import serve_control

    return serve_control(_settings(args), spare=args.spare)


def cmd_backend(args: argparse.Namespace) -> int:
    from stack.processes import serve_backend

    return serve_backend(_settings(args), spare=args.spare)


def cmd_stages(args: argparse.Namespace) -> int:
    from services.bus.config import open_session
    from services.stage.client import StageClient, list_stages

    settings = _settings(args)
    session = open_session(settings, listen=False)
    try:
        time.sleep(0.3)  # let gossip find the peers
        ids = list_stages(session, timeout_s=args.timeout)
        if args.json:
            print(json.dumps([StageClient(session, i).info().model_dump() for i in ids]))
        elif not ids:
            print(f"no stage on the bus at {settings.zenoh_endpoint}")
        for stage_id in ids if not args.json else []:
            info = StageClient(session, stage_id).info()
            status = StageClient(session, stage_id).status()
            axes = ", ".join(a.name for a in info.axes)
            kind = "simulated " + info.plant if info.simulated else info.plant
            print(f"{stage_id}\t{kind}\taxes {axes}\t{info.sample_rate:g} Hz\t{status.state}")
    finally:
        session.close()
    return 0


def cmd_bus_config(args: argparse.Namespace) -> int:
    """Print the Zenoh configuration a process of one role presents on this stack's bus (JSON, a
    valid JSON5 config file): what a vendor's process starts from (docs/stage-protocol.md §1)."""
    from services.bus.auth import ROLES
    from services.bus.config import config_entries, nested

    if args.role not in ROLES:
        raise SystemExit(f"piezolab bus-config: --role {args.role!r} is not one of {', '.join(ROLES)}")
    settings = _settings(args)
    settings = settings.model_copy(update={"data_dir": Path(settings.data_dir).resolve()})  # paths from anywhere
    # listen=False: an ephemeral port only; the well-known one is the stack's rendezvous point.
    print(json.dumps(nested(config_entries(settings, listen=False, role=args.role)), indent=2))
    return 0


def cmd_router(args: argparse.Namespace) -> int:
    """Run a Zenoh router session (multi-host deployments: services connect to it in client mode)."""
    from services.bus.config import open_session

    settings = _settings(args).model_copy(update={"zenoh_mode": "router"})
    session = open_session(settings)
    stop = {"now": False}
    signal.signal(signal.SIGTERM, lambda *_: stop.update(now=True))
    signal.signal(signal.SIGINT, lambda *_: stop.update(now=True))
    print(f"router ready at {settings.bus_scheme}/{settings.bind}:{settings.zenoh_port}", flush=True)
    while not stop["now"]:
        time.sleep(0.2)
    session.close()
    return 0


def _wait_until_backend_sees(settings: Settings, stage_ids: list[str], timeout_s: float = 60.0) -> None:
    """Until the backend lists every stage of the stack: peers meet by gossip a moment after
    they start, and "up" should mean a run can be submitted right away."""
    import urllib.request

    url = f"http://127.0.0.1:{settings.http_port}/api/stages"
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        try:
            with urllib.request.urlopen(url, timeout=5) as response:
                seen = {stage["id"] for stage in json.loads(response.read())["data"]}
            if set(stage_ids) <= seen:
                return
        except OSError:
            pass
        time.sleep(0.2)
    print(f"piezolab: the backend does not see every stage yet ({', '.join(stage_ids)}); going on", flush=True)


def cmd_up(args: argparse.Namespace) -> int:
    """Start the stack's processes, print where to find them, stop them on Ctrl-C or SIGTERM."""
    from services.bus.config import open_session
    from stack.launch import STATE_FILE
    from stack.supervise import Child, Supervisor

    settings = _settings(args)
    settings.data_dir.mkdir(parents=True, exist_ok=True)
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    signal.signal(signal.SIGINT, lambda *_: stop.set())
    # This process holds the bus's rendezvous port for as long as the stack runs.
    session = open_session(settings)
    children = [Child("stage", settings, f"stage {settings.stage_id} ready")]
    children += [Child(f"stage {extra.stage_id}", extra, f"stage {extra.stage_id} ready")
                 for extra in settings.extra_stage_settings()]
    children += [Child("ident", settings, f"ident {settings.ident_id} ready"),
                 Child("control", settings, f"control {settings.control_id} ready"),
                 Child("backend", settings, "backend ready at")]
    supervisor = Supervisor(children, standby=settings.standby, state_path=settings.data_dir / STATE_FILE)
    try:
        if not supervisor.start_all(stop.is_set):
            return 0
        _wait_until_backend_sees(settings, [settings.stage_id, *(e.stage_id for e in settings.extra_stage_settings())])
        print(f"piezolab is up (data in {settings.data_dir.resolve()})")
        print(f"  bus:      Zenoh {settings.zenoh_mode} at {settings.zenoh_endpoint}")
        print(f"  stage:    {settings.stage_id} (simulated {settings.plant}); list it with: piezolab stages")
        for extra in settings.extra_stage_settings():
            print(f"  stage:    {extra.stage_id} (simulated {extra.plant})")
        print(f"  ident:    {settings.ident_id} (identification jobs)")
        print(f"  control:  {settings.control_id} (tracking runs)")
        print(f"  REST API: http://{settings.bind}:{settings.http_port}/api/docs   (OpenAPI at /api/openapi.json)")
        print(f"  console:  http://{settings.bind}:{settings.http_port}/")
        print(f"  viser:    http://{settings.bind}:{settings.viser_port}/   (signal design, 3D view of the XY stage)")
        print("  a child that dies is restarted (stack/supervise.py)"
              + ("; a spare of each stands by to take over at once" if settings.standby else ""))
        print("Ctrl-C stops the stack.", flush=True)
        supervisor.start_spares()
        while not stop.wait(0.2):
            supervisor.check()
        return 0
    finally:
        supervisor.stop_all()
        session.close()


def cmd_bench(args: argparse.Namespace) -> int:
    from benchmarks import run_benchmark

    result = run_benchmark(args.name, _settings(args), out_dir=Path(args.out))
    if args.json:
        print(json.dumps(result))
    return 0


def cmd_batch(args: argparse.Namespace) -> int:
    from experiments.batch import ApiError, run_batch_file
    from experiments.specs import SpecError

    try:
        return run_batch_file(args.file, url=args.url, token=args.token, report_dir=args.report_dir,
                              wait=not args.no_wait)
    except (SpecError, ApiError, ConnectionError) as error:
        print(f"piezolab batch: {error}", file=sys.stderr)
        return 2


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="piezolab", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    commands = parser.add_subparsers(dest="command", required=True)

    up = commands.add_parser("up", help="start the whole stack on this machine")
    up.set_defaults(run=cmd_up)

    stage = commands.add_parser("stage", help="serve one stage on the bus")
    stage.set_defaults(run=cmd_stage)

    ident = commands.add_parser("ident", help="serve the identification service on the bus")
    ident.set_defaults(run=cmd_ident)

    control = commands.add_parser("control", help="serve the control service (tracking runs) on the bus")
    control.set_defaults(run=cmd_control)

    backend = commands.add_parser("backend", help="serve the REST API (FastAPI, uvicorn)")
    backend.set_defaults(run=cmd_backend)

    stages = commands.add_parser("stages", help="list the stages on the bus")
    stages.add_argument("--timeout", type=float, default=2.0, help="seconds to wait for answers")
    stages.add_argument("--json", action="store_true", help="print their info as JSON")
    stages.set_defaults(run=cmd_stages)

    bus_config = commands.add_parser("bus-config", help="print the Zenoh config of one role on this stack's bus "
                                                        "(credentials, certificates, access rules): a vendor's start")
    bus_config.add_argument("--role", default="stage", help="stage (default), control, ident, backend or tool")
    bus_config.set_defaults(run=cmd_bus_config)

    router = commands.add_parser("router", help="run a Zenoh router (several hosts)")
    router.set_defaults(run=cmd_router)

    bench = commands.add_parser("bench", help="run a benchmark and write benchmarks/results/NAME.json")
    from benchmarks import BENCHMARKS

    bench.add_argument("name", help=f"benchmark name: {', '.join(sorted(BENCHMARKS))}")
    bench.add_argument("--json", action="store_true", help="print the result JSON as the last stdout line")
    bench.add_argument("--out", default="benchmarks/results", help="directory for NAME.json")
    bench.set_defaults(run=cmd_bench)

    batch = commands.add_parser("batch", help="submit a batch spec over REST, show progress, write its report")
    batch.add_argument("file", help="batch spec (TOML), e.g. experiments/xt2013-tracking.toml")
    batch.add_argument("--url", default="http://127.0.0.1:8600", help="the backend's base URL")
    batch.add_argument("--token", default=None, help="bearer token (needed when the backend listens beyond loopback)")
    batch.add_argument("--report-dir", default="var/reports", help="reports go to REPORT_DIR/<batch name>/")
    batch.add_argument("--no-wait", action="store_true", help="submit, print the run ids and return")
    batch.set_defaults(run=cmd_batch)

    for sub in (up, stage, ident, control, backend, stages, bus_config, router, bench):
        _add_settings_flags(sub)
    for sub in (stage, ident, control, backend):
        sub.add_argument("--spare", action="store_true",
                         help="start, prepare, say 'standing by' and wait for 'take over' on stdin (stack/standby.py)")
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    return args.run(args)


if __name__ == "__main__":
    sys.exit(main())
