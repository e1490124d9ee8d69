"""``piezolab up``'s children, kept running: a child that dies is started again, with backoff.

A dead child used to stop the whole stack. Now the supervisor restarts it (0.5 s after
its death, doubling up to 10 s while it keeps dying within a minute of its start) and the
rest of the stack stays up: the stage goes to its safe state and frees its lease when its
controller vanishes, the backend marks the runs that were on a dead service (``failed``
with the reason) and a restarted backend marks the runs it had in flight ``interrupted``.
"""

from __future__ import annotations

import subprocess
import time
from dataclasses import dataclass, field
from pathlib import Path

from services.launch import start_service, stop_process
from services.settings import Settings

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

    @property
    def role(self) -> str:
        return self.name.split()[0]


class Supervisor:
    """Starts children in order, restarts any that dies, stops them in reverse order."""

    def __init__(self, children: list[Child], *, echo: bool = True, log=print) -> None:
        self.children = children
        self.echo = echo
        self.log = log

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
        now = time.monotonic()
        for child in self.children:
            process = child.process
            if child.restart_at is None and process is not None and process.poll() is not None:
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
