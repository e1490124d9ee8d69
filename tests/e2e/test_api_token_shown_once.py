"""The generated API token is shown once, on the operator's terminal, and kept nowhere but its file.

``piezolab up`` with ``api_auth = "token"`` on free loopback ports, three times:

- in a terminal (its output on a pseudo-terminal, as an operator starts it), on a fresh
  data directory: the token is shown exactly once; a real run is then submitted with it;
- again in a terminal, on the same data directory: the token is read from
  ``<data_dir>/api-token`` and shown zero times;
- with its output on a pipe (systemd's journal, ``piezolab up > up.log``), on a fresh data
  directory: the output names the file but never holds the token.

And no file under either data directory but ``api-token`` holds the token (the run store,
the run's log, ``up.json``, …).
"""

from __future__ import annotations

import os
import pty
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
from rest_client import request

from backend.auth import TOKEN_FILE
from stack.launch import free_port, settings_env
from stack.settings import Settings

pytestmark = pytest.mark.service

READY = b"piezolab is up"


class Up:
    """A ``piezolab up`` process we started, its whole output (stdout and stderr) collected as bytes."""

    def __init__(self, settings: Settings, *, terminal: bool) -> None:
        self.output = bytearray()
        if terminal:
            reader, writer = pty.openpty()  # the operator's terminal: isatty() on both of its streams
        else:
            reader, writer = os.pipe()
        self.process = subprocess.Popen([sys.executable, "-m", "cli.main", "up"], env=settings_env(settings),
                                        stdin=subprocess.DEVNULL, stdout=writer, stderr=writer,
                                        start_new_session=True)
        os.close(writer)
        self.reader = reader
        self.thread = threading.Thread(target=self._read, daemon=True)
        self.thread.start()

    def _read(self) -> None:
        while True:
            try:
                chunk = os.read(self.reader, 65536)
            except OSError:  # a pseudo-terminal's reader once the last writer is gone (EIO)
                break
            if not chunk:
                break
            self.output += chunk
        os.close(self.reader)

    def wait_ready(self, timeout_s: float = 240.0) -> None:
        deadline = time.monotonic() + timeout_s
        while READY not in self.output:
            assert self.process.poll() is None, f"piezolab up exited:\n{self.output.decode(errors='replace')}"
            assert time.monotonic() < deadline, f"piezolab up not ready:\n{self.output.decode(errors='replace')}"
            time.sleep(0.1)

    def stop(self) -> bytes:
        """SIGTERM (``up`` stops its children), then its output to the end."""
        if self.process.poll() is None:
            self.process.send_signal(signal.SIGTERM)
            try:
                self.process.wait(timeout=60)
            except subprocess.TimeoutExpired:
                self.process.kill()
                self.process.wait()
        self.thread.join(timeout=30)
        return bytes(self.output)


def _settings(data_dir: Path) -> Settings:
    return Settings(data_dir=data_dir, zenoh_port=free_port(), http_port=free_port(), viser_port=free_port(),
                    extra_stages=[], api_auth="token", standby=False)


def _up(settings: Settings, *, terminal: bool, then=None) -> bytes:
    up = Up(settings, terminal=terminal)
    try:
        up.wait_ready()
        if then is not None:
            then(f"http://127.0.0.1:{settings.http_port}")
    finally:
        output = up.stop()
    assert up.process.returncode == 0, output.decode(errors="replace")
    return output


def _files_holding(data_dir: Path, token: bytes) -> list[str]:
    return sorted(str(path.relative_to(data_dir)) for path in data_dir.rglob("*")
                  if path.is_file() and path.name != TOKEN_FILE and token in path.read_bytes())


def _a_run_with_the_token(token: str):
    def submit(base: str) -> None:
        spec = {"kind": "tracking", "stage": "xt1",
                "axes": {"x": {"controller": {"type": "pid", "kp": 0.39, "ki": 0.12, "kd": 0.31},
                               "reference": {"type": "xt_reference", "params": {"n_samples": 600}}}}}
        status, refused, _ = request(base, "POST", "/api/runs", spec)
        assert status == 401, refused  # api_auth = "token": the token is needed, so it is the one in use
        status, run, _ = request(base, "POST", "/api/runs", spec, headers={"Authorization": f"Bearer {token}"})
        assert status == 201, run
        deadline = time.monotonic() + 120
        while (run := request(base, "GET", f"/api/runs/{run['id']}")[1])["status"] in ("queued", "running"):
            assert time.monotonic() < deadline, run
            time.sleep(0.2)
        assert run["status"] == "succeeded", run
    return submit


def test_the_token_is_shown_once_on_the_terminal_and_kept_only_in_its_file(tmp_path):
    settings = _settings(tmp_path / "var")
    token_file = settings.data_dir / TOKEN_FILE
    submit = {}  # the token exists once the backend has started: read it then

    def first(base: str) -> None:
        submit["token"] = token_file.read_text().strip()
        _a_run_with_the_token(submit["token"])(base)

    output = _up(settings, terminal=True, then=first)
    token = submit["token"].encode()
    assert len(token) >= 32 and token_file.stat().st_mode & 0o777 == 0o600
    assert output.count(token) == 1, output.decode(errors="replace")

    again = _up(_settings(settings.data_dir), terminal=True)
    assert token_file.read_bytes().strip() == token  # the same token, read from its file
    assert again.count(token) == 0, again.decode(errors="replace")
    assert b"generated" not in again, again.decode(errors="replace")
    assert _files_holding(settings.data_dir, token) == []


def test_the_token_is_not_written_into_output_that_is_not_a_terminal(tmp_path):
    settings = _settings(tmp_path / "var")
    output = _up(settings, terminal=False)
    token_file = settings.data_dir / TOKEN_FILE
    token = token_file.read_bytes().strip()
    assert len(token) >= 32 and token_file.stat().st_mode & 0o777 == 0o600
    assert output.count(token) == 0, output.decode(errors="replace")
    assert str(token_file).encode() in output, output.decode(errors="replace")  # where to read it instead
    assert _files_holding(settings.data_dir, token) == []
