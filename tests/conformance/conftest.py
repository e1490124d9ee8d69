"""Fixtures of the stage conformance suite (docs/stage-protocol.md is the contract).

    pytest tests/conformance                       # starts a simulated stage itself
    pytest tests/conformance --stage ID [--zenoh-connect tcp/HOST:7447] [--zenoh-port P] [--zenoh-mode client]

The options are declared in tests/conftest.py. Without ``--stage`` the suite starts
``piezolab stage`` (simulated xt-stage) on a free Zenoh port in peer mode and joins it
with a session that does not listen on the well-known port; with ``--stage`` (peer mode) it
listens there when the port is free, so that a lone stage finds it.

The suite talks to the stage on the wire (raw Zenoh queries, frames decoded here) so
that it checks the protocol, not only the project's client; :class:`StageClient` is used
only where a test needs a whole operation as a means, not as the thing under test.
"""

from __future__ import annotations

import json
import math
import threading
import time
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Any, Callable, Iterator

import numpy as np
import pytest
import zenoh
from pydantic import ValidationError

from services.bus import frames, keys
from services.bus.config import open_session
from services.bus.messages import ErrorReply, LoopSummary, StageEvent, StageInfo, StageStatus
from services.stage.client import StageClient, list_stages
from stack.launch import free_port, stage_process
from stack.settings import Settings

JSON = zenoh.Encoding.APPLICATION_JSON
BINARY = zenoh.Encoding.APPLICATION_OCTET_STREAM
QUERY_TIMEOUT_S = 30.0
DISCOVERY_TIMEOUT_S = 30.0
LAUNCHED_STAGE_ID = "conformance"
# Big enough for the 3,000,000-sample abort test, small enough that the over-limit
# playback (max_samples + 1 samples of one axis) stays a 32 MB frame.
LAUNCHED_MAX_SAMPLES = 4_000_000
ALL_CAPABILITIES = ("playback", "remote_loop", "colocated_loop")


class StageReplyError(AssertionError):
    """The stage answered with an error reply where the test expected data."""

    def __init__(self, reply: ErrorReply) -> None:
        super().__init__(f"stage replied with error {reply.code!r}: {reply.message}")
        self.reply = reply


@dataclass
class Reply:
    """One reply of a query, as it came off the wire."""

    ok: bool
    key: str | None
    encoding: str
    payload: bytes

    def error(self) -> ErrorReply:
        assert not self.ok, "expected an error reply"
        try:
            return ErrorReply.model_validate_json(self.payload)
        except ValidationError as error:
            raise AssertionError(f"error reply is not an ErrorReply JSON object: {self.payload[:300]!r}\n{error}") from None


@dataclass
class Stream:
    """A streamed reply (playback, loop/run, loop/close): its frames, whole columns and summary."""

    frames: list[frames.Frame]
    columns: dict[str, np.ndarray]
    summary: LoopSummary

    def rows(self) -> int:
        return sum(frame.n_samples for frame in self.frames)


class Collector:
    """Samples received by a subscriber, with a wait for one that matches."""

    def __init__(self, decode: Callable[[bytes], Any]) -> None:
        self.items: list[Any] = []
        self.errors: list[str] = []
        self._decode = decode
        self._changed = threading.Condition()

    def __call__(self, sample: zenoh.Sample) -> None:
        try:
            item = self._decode(sample.payload.to_bytes())
        except Exception as error:  # recorded, asserted by the tests
            item = None
            self.errors.append(f"{type(error).__name__}: {error}")
        with self._changed:
            if item is not None:
                self.items.append(item)
            self._changed.notify_all()

    def wait_for(self, predicate: Callable[[Any], bool], what: str, timeout_s: float = 15.0) -> Any:
        deadline = time.monotonic() + timeout_s
        with self._changed:
            while True:
                for item in self.items:
                    if predicate(item):
                        return item
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    raise AssertionError(f"no {what} within {timeout_s} s; received {self.items[-20:]!r}")
                self._changed.wait(remaining)


class StageUnderTest:
    """The stage the suite runs against, reached over a Zenoh session."""

    ReplyError = StageReplyError  # tests reach helpers through the fixture, never by importing conftest

    def __init__(self, session: zenoh.Session, stage_id: str, launched: bool) -> None:
        self.session = session
        self.id = stage_id
        self.launched = launched
        self.client = StageClient(session, stage_id, timeout_s=QUERY_TIMEOUT_S)
        self._info: StageInfo | None = None

    # -- keys and static facts -----------------------------------------------------
    def key(self, topic: str) -> str:
        return keys.stage(self.id, topic)

    @property
    def info(self) -> StageInfo:
        if self._info is None:
            reply = self.query_json(keys.STAGE_INFO, None)
            self._info = StageInfo.model_validate(reply)
        return self._info

    @property
    def axes(self) -> list[str]:
        return [axis.name for axis in self.info.axes]

    def input_range(self, axis: str) -> tuple[float, float]:
        return next(a.input_range for a in self.info.axes if a.name == axis)

    def safe_value(self, axis: str) -> float:
        """The safe-state command of an axis: 0 V, or the nearest end of its rated range."""
        low, high = self.input_range(axis)
        return min(max(0.0, low), high)

    def require(self, capability: str) -> None:
        """Skip when the stage does not list ``capability``; the suite's own stage must list all."""
        if capability in self.info.capabilities:
            return
        if self.launched:
            pytest.fail(f"the simulated stage must list {capability!r} in info.capabilities, got {self.info.capabilities}")
        pytest.skip(f"stage {self.id!r} does not list {capability!r} in info.capabilities {self.info.capabilities}")

    def require_simulated(self, why: str) -> None:
        if not self.info.simulated:
            pytest.skip(f"{why}: holds only on a deterministic (simulated) plant; stage {self.id!r} has info.simulated = false")

    # -- raw queries -----------------------------------------------------------------
    def query(self, topic: str, payload: bytes | str | None = None, *, encoding: zenoh.Encoding | None = None,
              timeout_s: float = QUERY_TIMEOUT_S) -> list[Reply]:
        """Every reply to one query (consolidation NONE: streamed replies share one key)."""
        if isinstance(payload, str):
            payload = payload.encode()
        if encoding is None and payload is not None:
            encoding = BINARY if payload[:4] == frames.MAGIC else JSON
        options: dict[str, Any] = {"timeout": timeout_s, "consolidation": zenoh.ConsolidationMode.NONE}
        if payload is not None:
            options["payload"] = payload
            options["encoding"] = encoding
        replies = []
        for reply in self.session.get(self.key(topic), **options):
            if reply.ok is not None:
                sample = reply.ok
                replies.append(Reply(True, str(sample.key_expr), str(sample.encoding), sample.payload.to_bytes()))
            else:
                replies.append(Reply(False, None, str(reply.err.encoding), reply.err.payload.to_bytes()))
        return replies

    def query_json(self, topic: str, body: dict | None) -> dict:
        """A JSON request with exactly one JSON reply on the topic's own key."""
        payload = None if body is None else json.dumps(body)
        replies = self.query(topic, payload, encoding=JSON)
        assert replies, f"{topic}: no reply within {QUERY_TIMEOUT_S} s"
        assert len(replies) == 1, f"{topic}: expected one reply, got {len(replies)}"
        reply = replies[0]
        if not reply.ok:
            raise StageReplyError(reply.error())
        assert reply.key == self.key(topic), f"{topic}: reply on {reply.key!r}, expected {self.key(topic)!r}"
        assert reply.encoding.startswith("application/json"), f"{topic}: reply encoding {reply.encoding!r}"
        return json.loads(reply.payload)

    def expect_error(self, topic: str, payload: bytes | str | None, code: str, *,
                     encoding: zenoh.Encoding | None = None) -> ErrorReply:
        """The query must get exactly one reply: an ``ErrorReply`` with ``code``."""
        replies = self.query(topic, payload, encoding=encoding)
        assert replies, f"{topic}: no reply within {QUERY_TIMEOUT_S} s (expected a {code!r} error)"
        oks = [reply for reply in replies if reply.ok]
        assert not oks, f"{topic}: expected a {code!r} error, got {len(oks)} data replies"
        assert len(replies) == 1, f"{topic}: expected one error reply, got {len(replies)}"
        error = replies[0].error()
        assert replies[0].encoding.startswith("application/json"), f"{topic}: error encoding {replies[0].encoding!r}"
        assert error.code == code, f"{topic}: expected error {code!r}, got {error.code!r}: {error.message}"
        assert error.message, f"{topic}: error {code!r} without a message"
        return error

    def stream(self, topic: str, payload: bytes | str, *, timeout_s: float = QUERY_TIMEOUT_S) -> Stream:
        """A streamed operation: chunk frames (``final: false``), then one final frame with the summary."""
        replies = self.query(topic, payload, timeout_s=timeout_s)
        assert replies, f"{topic}: no reply within {timeout_s} s"
        errors = [reply for reply in replies if not reply.ok]
        if errors:
            assert len(replies) == 1, f"{topic}: an error reply must be the only reply, got {len(replies)} replies"
            raise StageReplyError(errors[0].error())
        received = []
        for index, reply in enumerate(replies):
            assert reply.key == self.key(topic), f"{topic}: reply {index} on {reply.key!r}, expected {self.key(topic)!r}"
            assert reply.encoding.startswith("application/octet-stream"), f"{topic}: reply {index} encoding {reply.encoding!r}"
            try:
                received.append(frames.decode(reply.payload))
            except frames.FrameError as error:
                raise AssertionError(f"{topic}: reply {index} is not a valid frame: {error}") from None
        for index, frame in enumerate(received):
            assert "final" in frame.header, f"{topic}: frame {index} has no 'final' in its header {frame.header}"
            assert frame.header["final"] is (index == len(received) - 1), (
                f"{topic}: frame {index} of {len(received)} has final={frame.header['final']!r}; only the last may be final")
        final = received[-1]
        assert "summary" in final.header, f"{topic}: the final frame has no summary: {final.header}"
        summary = LoopSummary.model_validate(final.header["summary"])
        data = [frame for frame in received if frame.n_samples]
        names = [list(frame.columns) for frame in data]
        assert all(n == names[0] for n in names), f"{topic}: frames of one reply carry different columns: {names}"
        columns = frames.concatenate(data) if data else {}
        if data:
            assert data[0].start_index == 0, f"{topic}: the first rows start at {data[0].start_index}, expected 0"
        return Stream(received, columns, summary)

    # -- state -------------------------------------------------------------------------
    def status(self) -> StageStatus:
        return StageStatus.model_validate(self.query_json(keys.STAGE_STATUS, None))

    def wait_status(self, predicate: Callable[[StageStatus], bool], what: str, timeout_s: float = 15.0) -> StageStatus:
        deadline = time.monotonic() + timeout_s
        while True:
            status = self.status()
            if predicate(status):
                return status
            if time.monotonic() > deadline:
                raise AssertionError(f"stage never reached: {what} (within {timeout_s} s); last status {status!r}")
            time.sleep(0.02)

    def ramp_samples(self, volts: float) -> int:
        """Samples of the safe-state ramp from ``volts`` to 0 V at 1 V/ms at this stage's sample rate."""
        return safe_ramp_samples(volts, self.info.sample_rate)

    def at_safe_state(self, status: StageStatus, axes: list[str] | None = None) -> bool:
        return all(status.last_applied[axis] == self.safe_value(axis) for axis in (axes or self.axes))

    def abort(self) -> dict:
        return self.query_json(keys.STAGE_ABORT, {})

    def settle(self) -> None:
        """Bring the stage back to a quiet state between tests (abort also clears a fault)."""
        self.abort()
        self.wait_status(lambda s: s.state != "running", "no operation running")
        self.abort()

    @contextmanager
    def subscribe(self, topic: str, decode: Callable[[bytes], Any]) -> Iterator[Collector]:
        collector = Collector(decode)
        subscriber = self.session.declare_subscriber(self.key(topic), collector)
        try:
            # A round trip after declaring, so the stage has seen the subscription.
            self.status()
            time.sleep(0.2)
            yield collector
        finally:
            subscriber.undeclare()

    # -- frames -------------------------------------------------------------------------
    @staticmethod
    def frame(columns: dict[str, Any], header: dict[str, Any] | None = None, start_index: int = 0) -> bytes:
        return frames.encode({name: np.asarray(values, dtype=np.float64) for name, values in columns.items()},
                             start_index=start_index, header=header)


def safe_ramp_samples(volts: float, sample_rate: float) -> int:
    """Samples of a ramp from ``volts`` to 0 V at 1 V/ms."""
    return max(1, math.ceil(abs(volts) * sample_rate / 1000.0 - 1e-9))


def _stage_settings(config: pytest.Config, **overrides: Any) -> Settings:
    values: dict[str, Any] = {}
    if config.getoption("--zenoh-port") is not None:
        values["zenoh_port"] = config.getoption("--zenoh-port")
    if config.getoption("--zenoh-connect"):
        values["zenoh_connect"] = list(config.getoption("--zenoh-connect"))
    if config.getoption("--zenoh-mode") is not None:
        values["zenoh_mode"] = config.getoption("--zenoh-mode")
    values.update(overrides)
    return Settings(**values)


def _wait_for_stage(session: zenoh.Session, stage_id: str, where: str) -> None:
    deadline = time.monotonic() + DISCOVERY_TIMEOUT_S
    while stage_id not in list_stages(session, timeout_s=1.0):
        if time.monotonic() > deadline:
            pytest.fail(f"no liveliness token of stage {stage_id!r} ({keys.stage(stage_id, keys.STAGE_ALIVE)}) "
                        f"on the bus at {where} within {DISCOVERY_TIMEOUT_S} s")
        time.sleep(0.1)


@pytest.fixture(scope="session")
def stage(pytestconfig: pytest.Config, tmp_path_factory: pytest.TempPathFactory) -> Iterator[StageUnderTest]:
    stage_id = pytestconfig.getoption("--stage")
    if stage_id is not None:
        settings = _stage_settings(pytestconfig)
        # In peer mode the suite listens on the well-known port when it is free (as every piezolab
        # process does), so a lone stage configured as docs/stage-protocol.md §1 says — listening on
        # an ephemeral port, connecting to the well-known one — meets it without a stack running.
        session = open_session(settings, listen=settings.zenoh_mode == "peer")
        try:
            _wait_for_stage(session, stage_id, ", ".join([settings.zenoh_endpoint, *settings.zenoh_connect]))
            yield StageUnderTest(session, stage_id, launched=False)
        finally:
            session.close()
        return
    # Our own simulated stage: explicit settings, so PIEZOLAB_* variables cannot redirect it.
    settings = _stage_settings(
        pytestconfig, zenoh_port=free_port(), zenoh_mode="peer", zenoh_connect=[], zenoh_config=None,
        bind="127.0.0.1", stage_id=LAUNCHED_STAGE_ID, plant="xt-stage", seed=0, watchdog_ms=50.0,
        max_samples=LAUNCHED_MAX_SAMPLES, data_dir=tmp_path_factory.mktemp("stage-var"),  # its bus secret
    )
    with stage_process(settings):
        session = open_session(settings, listen=False)
        try:
            _wait_for_stage(session, LAUNCHED_STAGE_ID, settings.zenoh_endpoint)
            yield StageUnderTest(session, LAUNCHED_STAGE_ID, launched=True)
        finally:
            session.close()


@pytest.fixture(autouse=True)
def quiet_stage(request: pytest.FixtureRequest) -> Iterator[None]:
    """Each test starts and ends with nothing running and no latched fault."""
    stage = request.getfixturevalue("stage")
    stage.settle()
    yield
    stage.settle()


@pytest.fixture
def events(stage: StageUnderTest) -> Iterator[Collector]:
    """Events published by the stage during the test (validated as StageEvent)."""
    with stage.subscribe(keys.STAGE_EVENTS, StageEvent.model_validate_json) as collector:
        yield collector
