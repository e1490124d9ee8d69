"""``piezolab up``'s children, kept running: a child that dies is started again, with backoff.

A dead child used to stop the whole stack. Now the supervisor restarts it (0.5 s after
its death, doubling up to 10 s while it keeps dying within a minute of its start) and the
rest of the stack stays up. With the ``standby`` setting (the default) each child also has
a spare, started once the stack is up and prepared like the child (stack/standby.py):
when the child dies its spare takes over at once, without the backoff and the several
seconds of a fresh start, and a new spare is started behind it. Meanwhile: the stage goes to its safe state and frees its lease when its
controller vanishes, the backend marks the runs that were on a dead service (``failed``
with the reason) and a restarted backend marks the runs it had in flight ``interrupted``.
"""

from __future__ import annotations

import json
import subprocess
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

from services.files import atomic_write
from stack.launch import STATE_FILE, drain_output, spawn_service, start_service, stop_process
from stack.settings import Settings
from stack.standby import TAKE_OVER

FIRST_BACKOFF_S = 0.5
MAX_BACKOFF_S = 10.0
STABLE_S = 60.0  # up this long: the next death starts the backoff afresh


@dataclass
class Child:
    name: str  # "stage", "stage xt2", "ident", "control", "backend"
    settings: Settings
    ready_line: str
    process: subprocess.Popen | None = None
    started: float = 0.0
    restarts: int = 0
    backoff_s: float = FIRST_BACKOFF_S
    restart_at: float | None = None
    history: list[str] = field(default_factory=list)
    spare: "Spare | None" = None

    @property
    def role(self) -> str:
        return self.name.split()[0]


class Spare:
    """A ``piezolab <role> --spare`` process: started now, ready once it says it stands by."""

    def __init__(self, child: Child, echo: bool) -> None:
        self.process = spawn_service(child.role, child.settings, extra_args=["--spare"], stdin=subprocess.PIPE)
        self.standing_by = threading.Event()
        drain_output(self.process, child.name, echo,
                     on_line=lambda line: self.standing_by.set() if line.rstrip().endswith("standing by") else None)

    @property
    def ready(self) -> bool:
        return self.standing_by.is_set() and self.process.poll() is None

    def take_over(self) -> bool:
        try:
            self.process.stdin.write(f"{TAKE_OVER}\n")
            self.process.stdin.flush()
            return True
        except (BrokenPipeError, OSError, ValueError):
            return False


class Supervisor:
    """Starts children in order, restarts any that dies, stops them in reverse order."""

    def __init__(self, children: list[Child], *, echo: bool = True, log=print, standby: bool = False,
                 state_path: Path | None = None) -> None:
        self.children = children
        self.echo = echo
        self.log = log
        self.standby = standby
        self.state_path = state_path
        self._state: list[dict] | None = None

    def state(self) -> list[dict]:
        """Each child's process id, restarts and spare (its process id and whether it stands by)."""
        return [{"name": child.name, "pid": child.process.pid if child.process else None, "restarts": child.restarts,
                 "spare_pid": child.spare.process.pid if child.spare else None,
                 "spare_ready": bool(child.spare and child.spare.ready)} for child in self.children]

    def _write_state(self) -> None:
        # <data_dir>/up.json, rewritten when it changes: what an operator (or a test) reads to see the stack's processes
        state = self.state()
        if self.state_path is not None and state != self._state:
            atomic_write(self.state_path, json.dumps({"children": state}, indent=1).encode())
            self._state = state

    def start_spares(self) -> None:
        """Start a spare for every child that has none (they prepare in the background)."""
        if self.standby:
            for child in self.children:
                if child.spare is None or child.spare.process.poll() is not None:
                    child.spare = Spare(child, self.echo)

    def start_all(self, stop_requested=lambda: False) -> bool:
        for child in self.children:
            self._start(child)
            if stop_requested():
                return False
        return True

    def _start(self, child: Child) -> None:
        child.process = start_service(child.role, child.settings, ready_line=child.ready_line, echo=self.echo)
        child.started = time.monotonic()
        child.restart_at = None

    def check(self) -> None:
        """Restart whatever died (once its backoff has passed); call this every fraction of a second."""
        self._check()
        self._write_state()

    def _check(self) -> None:
        now = time.monotonic()
        for child in self.children:
            process = child.process
            if child.restart_at is None and process is not None and process.poll() is not None:
                spare = child.spare
                if spare is not None and spare.ready and spare.take_over():
                    # The spare is the child now; it starts as a fresh process would, and if it
                    # fails (its id still on the bus) it exits and the next check restarts it.
                    note = (f"{child.name} (pid {process.pid}) exited with {process.returncode}; "
                            f"its spare (pid {spare.process.pid}) takes over")
                    child.history.append(note)
                    self.log(f"piezolab: {note}", flush=True)
                    child.process, child.spare, child.started = spare.process, None, now
                    child.restarts += 1
                    self.start_spares()
                    continue
                if now - child.started > STABLE_S:
                    child.backoff_s = FIRST_BACKOFF_S
                child.restart_at = now + child.backoff_s
                note = (f"{child.name} (pid {process.pid}) exited with {process.returncode}; "
                        f"restarting it in {child.backoff_s:.1f} s")
                child.history.append(note)
                self.log(f"piezolab: {note}", flush=True)
                child.backoff_s = min(MAX_BACKOFF_S, child.backoff_s * 2)
            if child.restart_at is not None and now >= child.restart_at:
                try:
                    self._start(child)
                    child.restarts += 1
                    self.log(f"piezolab: {child.name} restarted (pid {child.process.pid})", flush=True)
                except RuntimeError as error:  # did not become ready: try again after a longer wait
                    child.restart_at = time.monotonic() + child.backoff_s
                    child.backoff_s = min(MAX_BACKOFF_S, child.backoff_s * 2)
                    self.log(f"piezolab: {child.name} did not come back ({error}); trying again", flush=True)

    def stop_all(self) -> None:
        for child in reversed(self.children):
            if child.spare is not None:
                stop_process(child.spare.process)
            if child.process is not None:
                stop_process(child.process)


def children_of(pid: int) -> dict[int, str]:
    """The processes ``pid`` started (Linux /proc), with their command lines (for tests and ``bench faults``)."""
    found = {}
    for task in Path(f"/proc/{pid}/task").iterdir():
        for child in (task / "children").read_text().split():
            try:
                found[int(child)] = Path(f"/proc/{child}/cmdline").read_bytes().replace(b"\0", b" ").decode()
            except FileNotFoundError:  # gone meanwhile
                pass
    return found
