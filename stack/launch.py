"""Start piezolab service processes and know when they are ready (used by ``up``, benchmarks, tests).

Only processes started here are stopped here, by their PID.
"""

from __future__ import annotations

import json
import os
import random
import socket
import subprocess
import sys
import threading
import time
from contextlib import contextmanager
from pathlib import Path
from typing import Callable, Iterator

from backend.config import RELAYED_TO_TERMINAL_ENV
from stack.settings import Settings


# The `piezolab` command, as the console script runs it (cli/main.py). A child is started by
# this module's name, never imported here: the command sits above the stack and starts it.
PIEZOLAB = [sys.executable, "-m", "cli.main"]

_handed_out: set[int] = set()


def _ephemeral_range() -> tuple[int, int]:
    try:
        low, high = map(int, Path("/proc/sys/net/ipv4/ip_local_port_range").read_text().split())
        return low, high
    except (OSError, ValueError):
        return 32768, 60999  # Linux's default


def free_port(host: str = "127.0.0.1") -> int:
    """A TCP port that was free a moment ago on ``host``, below the kernel's ephemeral range.

    A port the kernel picks for ``bind(0)`` comes from the ephemeral range, where every
    process that starts later (each Zenoh session listens on an ephemeral port too) may be
    given it before our process binds it. Below that range only explicit binds take ports,
    and this process never hands out the same one twice.
    """
    low, _ = _ephemeral_range()
    candidates = list(range(max(1024, low - 12000), low))
    random.shuffle(candidates)
    for port in candidates:
        if port in _handed_out:
            continue
        with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as probe:
            try:
                probe.bind((host, port))
            except OSError:
                continue
        _handed_out.add(port)
        return port
    raise RuntimeError(f"no free TCP port on {host} below {low}")


def settings_env(settings: Settings) -> dict[str, str]:
    """The environment that gives a child process exactly ``settings``."""
    env = {key: value for key, value in os.environ.items() if not key.startswith("PIEZOLAB_")}
    for name, value in settings.model_dump(mode="json").items():
        if value is None:
            continue
        env[f"PIEZOLAB_{name.upper()}"] = ",".join(value) if isinstance(value, list) else str(value)
    return env


def stop_child_with_parent() -> None:
    """In the child: get SIGTERM when the parent dies, even by SIGKILL (Linux), so no service is orphaned."""
    if sys.platform.startswith("linux"):
        import ctypes
        import signal

        PR_SET_PDEATHSIG = 1
        ctypes.CDLL("libc.so.6", use_errno=True).prctl(PR_SET_PDEATHSIG, signal.SIGTERM)


def relays_to_terminal(echo: bool) -> bool:
    """Whether a child whose output we ``echo`` is heard on a terminal (ours is one), not in a log."""
    try:
        return echo and sys.stdout.isatty()
    except (AttributeError, ValueError):
        return False


def spawn_service(role: str, settings: Settings, *, extra_args: list[str] | None = None,
                  prefix: list[str] | None = None, stdin: int | None = None,
                  to_terminal: bool = False) -> subprocess.Popen:
    """Start ``piezolab <role>`` with exactly ``settings``, its output on one text pipe; do not wait.
    ``to_terminal``: that pipe is relayed to a terminal (``relays_to_terminal``)."""
    env = settings_env(settings)
    if to_terminal:
        env[RELAYED_TO_TERMINAL_ENV] = "1"
    return subprocess.Popen(
        [*(prefix or []), *PIEZOLAB, role, *(extra_args or [])], env=env,
        stdin=stdin, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, bufsize=1,
        preexec_fn=stop_child_with_parent,
    )


def drain_output(process: subprocess.Popen, name: str, echo: bool,
                 on_line: Callable[[str], None] | None = None) -> threading.Thread:
    """Read the child's output to its end on a thread of its own (the child never blocks on a full
    pipe), handing each line to ``on_line`` and, with ``echo``, to our output prefixed with ``name``."""
    def drain() -> None:
        forward = echo
        for line in process.stdout:
            if on_line is not None:
                on_line(line)
            if forward:
                try:
                    print(f"[{name}] {line}", end="", flush=True)
                except (BrokenPipeError, ValueError):  # our own stdout went away: keep draining
                    forward = False

    thread = threading.Thread(target=drain, name=f"output {name}", daemon=True)
    thread.start()
    return thread


def start_service(role: str, settings: Settings, *, ready_line: str, timeout_s: float = 60.0,
                  extra_args: list[str] | None = None, echo: bool = False,
                  prefix: list[str] | None = None) -> subprocess.Popen:
    """Start ``piezolab <role>`` and wait until it prints ``ready_line`` (fail with its output otherwise).

    With ``echo``, the child's output is forwarded to ours, each line prefixed with the role.
    ``prefix`` runs it through a command that then executes it (``ip netns exec NAME``: the
    child keeps the process id, so stopping it stops the service).
    """
    process = spawn_service(role, settings, extra_args=extra_args, prefix=prefix, to_terminal=relays_to_terminal(echo))
    deadline = time.monotonic() + timeout_s
    seen: list[str] = []
    while time.monotonic() < deadline:
        line = process.stdout.readline()
        if not line:
            if process.poll() is not None:
                break
            continue
        seen.append(line)
        if ready_line in line:
            if echo:
                print("".join(f"[{role}] {early}" for early in seen), end="", flush=True)
            drain_output(process, role, echo)
            return process
    stop_process(process)
    raise RuntimeError(f"piezolab {role} did not become ready within {timeout_s} s:\n{''.join(seen)}")


def stop_process(process: subprocess.Popen, timeout_s: float = 10.0) -> None:
    """Ask a process we started to stop (SIGTERM), then kill it if it does not."""
    if process.poll() is None:
        process.terminate()
        try:
            process.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            process.kill()
            process.wait()


@contextmanager
def running(settings: Settings, *services: tuple[str, str], timeout_s: float = 60.0) -> Iterator[list[subprocess.Popen]]:
    """``piezolab <role>`` processes for the duration of a ``with`` block: ``services`` are
    (role, ready line) pairs, started in order (each ready before the next starts) and
    stopped in reverse order, also when a later one fails to start."""
    started: list[subprocess.Popen] = []
    try:
        for role, ready_line in services:
            started.append(start_service(role, settings, ready_line=ready_line, timeout_s=timeout_s))
        yield started
    finally:
        for process in reversed(started):
            stop_process(process)


@contextmanager
def stage_process(settings: Settings, timeout_s: float = 60.0) -> Iterator[subprocess.Popen]:
    """A ``piezolab stage`` process for the duration of a ``with`` block."""
    with running(settings, ("stage", f"stage {settings.stage_id} ready"), timeout_s=timeout_s) as (process,):
        yield process


# What `piezolab up` (stack/supervise.py) writes into its data directory, and its reader: which
# process serves each child (benchmarks and tests read it; the supervisor beside it writes it).
STATE_FILE = "up.json"


def read_state(data_dir: Path) -> list[dict]:
    """``Supervisor.state()`` as the ``piezolab up`` of ``data_dir`` last wrote it (empty before its first write)."""
    try:
        return json.loads((Path(data_dir) / STATE_FILE).read_text())["children"]
    except (OSError, ValueError, KeyError):
        return []


def serving_child(data_dir: Path, name: str) -> int | None:
    """The process id serving child ``name`` of the ``piezolab up`` whose data directory is ``data_dir``
    (from its ``up.json``; a spare that took over still has ``--spare`` in its command line), or None."""
    pid = next((child["pid"] for child in read_state(data_dir) if child["name"] == name), None)
    return pid if pid is not None and Path(f"/proc/{pid}").exists() else None
