"""The stage service on the bus: one stage, its queryables, publishers and liveliness token.

Transport only: requests are decoded and validated here, then handed to the
:class:`~services.stage.executor.Executor`; docs/stage-protocol.md is the contract.
Each queryable has its own worker thread, so ``status`` and ``abort`` answer while a
long playback runs.
"""

from __future__ import annotations

import functools
import json
import logging
import struct
import threading
import time
from typing import Any, Callable

import numpy as np
import zenoh
from pydantic import BaseModel, ValidationError

from piezolab.control import CONTROLLER_TYPES, controller_from_json
from piezolab.control.compiled import STEP_CLAMPED, STEP_OK, CompiledRow
from piezolab.control.tracking import PrePositioner
from services.bus import frames, keys, rpc
from services.bus.rpc import RequestError
from services.bus.rpc import invalid as _invalid
from services.bus.messages import (
    AbortRequest, AcquireRequest, AxisInfo, LeaseReply, LoopCloseRequest, LoopOpenReply,
    LoopOpenRequest, LoopRunRequest, LoopSummary, PlaybackRequest, Progress, ReleaseRequest,
    StageEvent, StageInfo, StageStatus,
)
from services.stage.driver import StageDriver
from services.stage.executor import Aborted, Busy, Executor, Faulted, Outcome
from services.presence import refuse_if_present
from services.stage.leases import BadLease, Lease, LeaseManager, StageBusy

log = logging.getLogger("piezolab.stage")

JSON = zenoh.Encoding.APPLICATION_JSON
BINARY = zenoh.Encoding.APPLICATION_OCTET_STREAM
WATCHDOG_PERIOD_S = 0.005
CLOSE_WAIT_S = 5.0  # on close: how long the stopped operations may take to send their last frames


def _reraise(error: BaseException, _query: zenoh.Query) -> None:
    """An error caught on the step's compiled path, raised again inside :func:`rpc.handle` (which reports it)."""
    raise error


class _StepFrames:
    """The fixed layout of one remote loop's ``loop/step`` frames (docs/stage-protocol.md §5, §13).

    Every step of a loop carries the same header and columns; only the values change, and
    likewise every reply. So the first request is decoded in full (:func:`frames.decode`)
    and its bytes up to the data are kept: a later request with exactly those bytes, and
    the length of one row, is that same frame with new values, read without JSON. Replies
    are the bytes :func:`frames.encode` gives, its header encoded once (:attr:`reply_template`,
    whose last words are y(k+1) of every stage axis). A frame's data starts 8-aligned and is float64.

    When the learnt request's columns are the loop axes' commands in loop order (what
    :class:`~services.stage.client.RemoteLoop` sends), :attr:`hot_prefix` is its bytes up
    to the data: the executor's compiled row can take such requests as they are.
    """

    def __init__(self, token: str, stage_axes: tuple[str, ...], loop_axes: list[str]) -> None:
        self.token = token
        self._loop_columns = [f"{axis}.command" for axis in loop_axes]
        names = [f"{axis}.measured" for axis in stage_axes]
        self.reply_template = frames.encode({name: np.zeros(1) for name in names}, header={"loop": token})
        self._reply_prefix = frames.row_prefix(self.reply_template, len(names))
        self._request_prefix: bytes | None = None
        self._request_length = 0
        self._request_axes: list[tuple[int, str]] = []
        self._request_format: struct.Struct | None = None
        self.hot_prefix: bytes | None = None

    def learn(self, payload: bytes, frame: frames.Frame) -> None:
        """Keep the layout of a fully decoded one-row request of this loop."""
        if frame.n_samples != 1 or frame.start_index != 0 or set(frame.header) != {"loop"}:
            return
        names = list(frame.columns)
        self._request_prefix = frames.row_prefix(payload, len(names))
        self._request_length = len(payload)
        self._request_axes = [(i, name.split(".")[0]) for i, name in enumerate(names) if name.endswith(".command")]
        self._request_format = struct.Struct(f"<{len(names)}d")
        self.hot_prefix = self._request_prefix if names == self._loop_columns else None

    def _is_learnt(self, payload: bytes) -> bool:
        prefix = self._request_prefix
        return prefix is not None and len(payload) == self._request_length and payload.startswith(prefix)

    def read(self, payload: bytes) -> dict[str, float] | None:
        """The commands of a request in the learnt layout, else None (decode it in full)."""
        if not self._is_learnt(payload):
            return None
        values = self._request_format.unpack_from(payload, len(self._request_prefix))
        return {axis: values[i] for i, axis in self._request_axes}

    def reply(self, measured: np.ndarray) -> bytes:
        return self._reply_prefix + np.ascontiguousarray(measured, dtype="<f8").tobytes()


class StageService:
    """Serves one :class:`StageDriver` as stage ``stage_id`` on a Zenoh session."""

    def __init__(self, session: zenoh.Session, stage_id: str, driver: StageDriver, *,
                 watchdog_ms: float = 50.0, max_samples: int = 10_000_000) -> None:
        self.session = session
        self.stage_id = keys.check_id(stage_id)
        refuse_if_present(session, keys.stage(stage_id, keys.STAGE_ALIVE), f"stage {stage_id!r}")
        self.driver = driver
        self.max_samples = max_samples
        self.watchdog_ms = watchdog_ms
        self.leases = LeaseManager()
        self._owner_watch: tuple[Lease, Any] | None = None  # the lease whose holder's liveliness we follow
        self._loop_lease = None  # the lease a remote loop runs under, until loop/close
        self._last_owner = ""  # who ran the last loop (its lease holder)
        self._step_frames: _StepFrames | None = None  # the open remote loop's step-frame layout
        # The hot path of loop/step (_on_step_query): the open loop's compiled row and its reply frame.
        self._frame_row: CompiledRow | None = None
        self._frame_reply = b""
        self._publishers = {
            topic: session.declare_publisher(keys.stage(stage_id, topic))
            for topic in keys.STAGE_PUBLISHED_TOPICS
        }
        self.executor = Executor(
            driver, watchdog_ms=watchdog_ms, on_telemetry=self._publish_telemetry,
            on_progress=self._publish_progress, on_event=self._publish_event,
        )
        handlers: dict[str, Callable[[zenoh.Query], None]] = {
            keys.STAGE_INFO: self._on_info,
            keys.STAGE_STATUS: self._on_status,
            keys.STAGE_ACQUIRE: self._on_acquire,
            keys.STAGE_RELEASE: self._on_release,
            keys.STAGE_PLAYBACK: self._on_playback,
            keys.STAGE_LOOP_RUN: self._on_loop_run,
            keys.STAGE_LOOP_OPEN: self._on_loop_open,
            keys.STAGE_LOOP_STEP: self._on_loop_step,
            keys.STAGE_LOOP_CLOSE: self._on_loop_close,
            keys.STAGE_ABORT: self._on_abort,
            keys.STAGE_LAST_RECORD: self._on_last_record,
        }
        self._stopping = threading.Event()
        self._operations: set[threading.Thread] = set()  # playbacks and co-located loops being answered
        self._queryables = []
        self._threads = []
        for topic, handler in handlers.items():
            key = keys.stage(stage_id, topic)
            if topic == keys.STAGE_LOOP_STEP:
                # The remote loop's hot path is answered in Zenoh's own thread, as it arrives:
                # handing each step to a serving thread costs a thread wake-up per sample.
                self._step_key = zenoh.KeyExpr(key)
                self._step_key_name = key
                self._queryables.append(session.declare_queryable(key, self._on_step_query))
                continue
            queryable = session.declare_queryable(key)
            self._queryables.append(queryable)
            thread = threading.Thread(target=self._serve, args=(queryable, key, handler), name=f"stage-{topic}", daemon=True)
            thread.start()
            self._threads.append(thread)
        watchdog = threading.Thread(target=self._watchdog, name="stage-watchdog", daemon=True)
        watchdog.start()
        self._threads.append(watchdog)
        # Which session is the stage: a client takes answers on this stage's keys from that session only.
        self._session_token = session.liveliness().declare_token(keys.stage_session(stage_id, session.info.zid()))
        # Announced last: a client that sees the token finds every queryable ready.
        self._token = session.liveliness().declare_token(keys.stage(stage_id, keys.STAGE_ALIVE))

    # -- life cycle ---------------------------------------------------------------
    def close(self) -> None:
        """Abort what runs (safe state), let its reply finish, withdraw the liveliness token and the queryables.

        The stopped operation's last frames (the rows not sent yet, and the summary) go out
        before the queryables do: a stage stopped with SIGTERM loses no recorded sample.
        """
        self._stopping.set()
        self.executor.abort("stage service stopping")
        deadline = time.monotonic() + CLOSE_WAIT_S
        for thread in list(self._operations):
            thread.join(timeout=max(0.0, deadline - time.monotonic()))
        self._token.undeclare()
        self._session_token.undeclare()
        for queryable in self._queryables:
            queryable.undeclare()
        for publisher in self._publishers.values():
            publisher.undeclare()

    def wait(self) -> None:
        self._stopping.wait()

    def _watchdog(self) -> None:
        while not self._stopping.wait(WATCHDOG_PERIOD_S):
            if self.executor.check_watchdog():
                lease = self._loop_lease
                if lease is not None:
                    self.leases.renew(lease)  # a loop stepping on the hot path keeps its lease from here

    def _serve(self, queryable: Any, key: str, handler: Callable[[zenoh.Query], None]) -> None:
        long_running = key.endswith((f"/{keys.STAGE_PLAYBACK}", f"/{keys.STAGE_LOOP_RUN}"))
        for query in queryable:
            if long_running:
                # A second playback while one runs must get `busy` at once, not wait in this
                # queryable's queue and then run after the first.
                thread = threading.Thread(target=self._handle_operation, args=(query, key, handler), name=f"stage-{key}",
                                          daemon=True)
                self._operations.add(thread)
                thread.start()
            else:
                self._handle(query, key, handler)

    def _handle(self, query: zenoh.Query, key: str, handler: Callable[[zenoh.Query], None]) -> None:
        rpc.handle(query, key, handler)

    def _handle_operation(self, query: zenoh.Query, key: str, handler: Callable[[zenoh.Query], None]) -> None:
        try:
            rpc.handle(query, key, handler)
        finally:
            self._operations.discard(threading.current_thread())

    # -- publishing -----------------------------------------------------------------
    def _publish_telemetry(self, columns: dict[str, np.ndarray], start: int) -> None:
        # Telemetry is for watching: at most ~1000 rows per frame; the full record goes in the reply.
        n_samples = len(next(iter(columns.values())))
        step = max(1, -(-n_samples // 1000))  # ceiling: never more than 1000 rows
        decimated = {name: values[::step] for name, values in columns.items()}
        header = {"operation": self.executor.operation, "decimation": step, "rows": n_samples}
        self._publishers[keys.STAGE_TELEMETRY].put(frames.encode(decimated, start_index=start, header=header), encoding=BINARY)

    def _publish_progress(self, operation: str, done: int, total: int) -> None:
        message = Progress(operation=operation, done=done, total=total)
        self._publishers[keys.STAGE_PROGRESS].put(message.model_dump_json(), encoding=JSON)

    def _publish_event(self, event: str, detail: str) -> None:
        self._publishers[keys.STAGE_EVENTS].put(StageEvent(event=event, detail=detail).model_dump_json(), encoding=JSON)

    # -- helpers ----------------------------------------------------------------------
    def info(self) -> StageInfo:
        info = self.driver.info
        axis_infos = [
            AxisInfo(name=axis, input_range=info.input_range, output_range=info.output_range, sensor_range=info.sensor_range)
            for axis in info.axes
        ]
        return StageInfo(
            id=self.stage_id, plant=info.name, simulated=info.simulated, sample_rate=info.sample_rate,
            axes=axis_infos, internal_signals=list(info.internal_signals), max_samples=self.max_samples,
            watchdog_ms=self.watchdog_ms, capabilities=["playback", "remote_loop", "colocated_loop"],
            controllers=sorted(CONTROLLER_TYPES),
        )

    def _reply_json(self, query: zenoh.Query, topic: str, message: BaseModel) -> None:
        query.reply(keys.stage(self.stage_id, topic), message.model_dump_json(), encoding=JSON)

    def _json_request(self, query: zenoh.Query, model: type[BaseModel]) -> Any:
        return rpc.parse(query, model)

    def _frame_request(self, query: zenoh.Query, model: type[BaseModel]) -> tuple[Any, frames.Frame]:
        if query.payload is None:
            raise RequestError("invalid", "payload: a sample frame is required", field="payload")
        try:
            frame = frames.decode(query.payload.to_bytes())
        except frames.FrameError as error:
            raise RequestError("invalid", f"payload: {error}", field="payload") from None
        try:
            request = model.model_validate(frame.header)
        except ValidationError as error:
            raise _invalid(error) from None
        if frame.n_samples > self.max_samples:
            raise RequestError("invalid", f"n_samples: {frame.n_samples} exceeds this stage's maximum of {self.max_samples}",
                               field="n_samples", limit=self.max_samples)
        if frame.n_samples == 0:
            raise RequestError("invalid", "n_samples: the frame holds no samples", field="n_samples", limit=1)
        return request, frame

    def _axis_columns(self, frame: frames.Frame, signal: str) -> tuple[list[str], np.ndarray]:
        """Axes named by ``<axis>.<signal>`` columns, in the stage's axis order, and their (n, k) data."""
        axes = self.driver.info.axes
        expected = {f"{axis}.{signal}" for axis in axes}
        unknown = sorted(set(frame.columns) - expected)
        if unknown:
            raise RequestError("invalid", f"columns: unknown column {unknown[0]!r}; expected some of {sorted(expected)}",
                               field="columns")
        present = [axis for axis in axes if f"{axis}.{signal}" in frame.columns]
        return present, np.column_stack([frame.columns[f"{axis}.{signal}"] for axis in present])

    def _enter(self, lease_token: str | None, operation: str):
        loop_lease = self._loop_lease
        if loop_lease is not None and self.executor.state != "running":
            # A remote loop's implicit lease outlives nothing: e.g. a loop ended by its watchdog
            # or an abort and never closed. (Only that lease: dropping any implicit lease here
            # would free the stage under an operation that has entered but not yet begun.)
            self.leases.leave(loop_lease)
            self._loop_lease = None
        try:
            return self.leases.enter(lease_token, operation)
        except StageBusy as error:
            raise RequestError("busy", str(error)) from None
        except BadLease as error:
            raise RequestError("lease", str(error), field="lease") from None

    def _stream_result(self, query: zenoh.Query, topic: str, lease: Lease, run: Callable[[Callable], Outcome]) -> None:
        """Run an operation, replying each recorded chunk as a frame; the last frame carries the summary."""
        key = keys.stage(self.stage_id, topic)

        def on_chunk(columns: dict[str, np.ndarray], start: int) -> None:
            self.leases.renew(lease)  # an operation longer than the lease's ttl keeps it
            # Sent at once, none held back for the summary to ride on: a stage killed mid-run
            # has sent every chunk its telemetry counted (the summary follows in a frame of its own).
            query.reply(key, frames.encode(columns, start_index=start, header={"final": False}), encoding=BINARY)

        try:
            outcome = run(on_chunk)
        except Busy as error:
            raise RequestError("busy", str(error)) from None
        summary = LoopSummary(**outcome.__dict__).model_dump()
        query.reply(key, frames.encode({}, start_index=outcome.n_samples, header={"final": True, "summary": summary}),
                    encoding=BINARY)

    # -- handlers -----------------------------------------------------------------------
    def _on_info(self, query: zenoh.Query) -> None:
        self._reply_json(query, keys.STAGE_INFO, self.info())

    def _on_status(self, query: zenoh.Query) -> None:
        executor = self.executor
        status = StageStatus(
            id=self.stage_id, state=executor.state, operation=executor.operation, owner=self.leases.owner,
            fault=executor.fault, saturation_counts=dict(executor.guard.saturation_counts),
            last_applied={axis: float(value) for axis, value in zip(self.driver.info.axes, executor.last_applied)},
            # Between operations only: measure() does not advance time, but a loop owns the driver while it runs.
            position=({axis: float(value) for axis, value in zip(self.driver.info.axes, self.driver.measure())}
                      if executor.state == "idle" else {}),
        )
        self._reply_json(query, keys.STAGE_STATUS, status)

    def _on_acquire(self, query: zenoh.Query) -> None:
        request = self._json_request(query, AcquireRequest)
        if request.owner_alive is not None and not any(
                reply.ok is not None for reply in self.session.liveliness().get(request.owner_alive, timeout=1.0)):
            raise RequestError("invalid", f"owner_alive: no liveliness token {request.owner_alive!r} on the bus",
                               field="owner_alive")
        try:
            lease = self.leases.acquire(request.owner, request.ttl_s, request.lease)
        except StageBusy as error:
            raise RequestError("busy", str(error)) from None
        except BadLease as error:
            raise RequestError("lease", str(error), field="lease") from None
        self._watch_owner(lease, request.owner_alive)
        self._reply_json(query, keys.STAGE_ACQUIRE, LeaseReply(lease=lease.token, owner=lease.owner, expires_in_s=lease.ttl_s))

    def _watch_owner(self, lease: Lease, alive_key: str | None) -> None:
        """Follow the holder's liveliness token: when it goes (the holder died or left), the lease ends."""
        previous, self._owner_watch = self._owner_watch, None
        if previous is not None:
            previous[1].undeclare()
        if alive_key is None:
            return

        def on_liveliness(sample: zenoh.Sample) -> None:
            if sample.kind == zenoh.SampleKind.DELETE:
                # On Zenoh's thread, and without a lock: the loop's kernel stops at its next
                # check (1 ms of stage time) at once; the rest (event, ramp, lease) waits for
                # locks, so it runs on a thread of its own.
                if self.leases.holds(lease):
                    self.executor.stop_now(_holder_gone(lease, alive_key))
                threading.Thread(target=self._owner_gone, args=(lease, alive_key), name="stage-owner-gone",
                                 daemon=True).start()

        self._owner_watch = (lease, self.session.liveliness().declare_subscriber(alive_key, on_liveliness, history=True))

    def _owner_gone(self, lease: Lease, alive_key: str) -> None:
        """The lease holder's token went: stop what runs under its lease (safe state) and free the stage."""
        if self.leases.abort_current() is not lease:
            return  # released or replaced meanwhile
        self.executor.abort(_holder_gone(lease, alive_key))  # announces the abort (event `aborted`) when something ran
        self.leases.drop(lease)
        watch = self._owner_watch
        if watch is not None and watch[0] is lease:
            self._owner_watch = None
            watch[1].undeclare()

    def _on_release(self, query: zenoh.Query) -> None:
        request = self._json_request(query, ReleaseRequest)
        try:
            self.leases.release(request.lease)
        except BadLease as error:
            raise RequestError("lease", str(error), field="lease") from None
        watch = self._owner_watch
        if watch is not None and watch[0].token == request.lease:
            self._owner_watch = None
            watch[1].undeclare()
        self._reply_json(query, keys.STAGE_RELEASE, LeaseReply(lease=request.lease, owner="", expires_in_s=0.0))

    def _on_playback(self, query: zenoh.Query) -> None:
        request, frame = self._frame_request(query, PlaybackRequest)
        axes, data = self._axis_columns(frame, "command")
        lease = self._enter(request.lease, "playback")
        try:
            commands = np.tile(self.executor.last_applied, (frame.n_samples, 1))
            for column, axis in enumerate(axes):
                commands[:, self.driver.info.axes.index(axis)] = data[:, column]
            self._stream_result(query, keys.STAGE_PLAYBACK, lease, lambda on_chunk: self.executor.playback(
                commands, chunk_samples=request.chunk_samples, include_internal=request.include_internal,
                reset=request.reset, on_chunk=on_chunk, cancelled=lambda: lease.aborted))
        finally:
            self.leases.leave(lease)

    def _on_loop_run(self, query: zenoh.Query) -> None:
        request, frame = self._frame_request(query, LoopRunRequest)
        axes, reference = self._axis_columns(frame, "reference")
        if sorted(axes) != sorted(request.controllers):
            raise RequestError("invalid", f"controllers: need one controller per reference column; references for {axes}, "
                               f"controllers for {sorted(request.controllers)}", field="controllers")
        controllers = {}
        for axis in axes:
            try:
                controllers[axis] = controller_from_json(request.controllers[axis])
            except (ValueError, TypeError) as error:
                raise RequestError("invalid", f"controllers.{axis}: {error}", field=f"controllers.{axis}") from None
        preposition = None
        if request.preposition is not None:
            if sorted(request.preposition) != sorted(axes):
                raise RequestError("invalid", f"preposition: need one set-point per loop axis {axes}, got "
                                   f"{sorted(request.preposition)}", field="preposition")
            preposition = PrePositioner([request.preposition[axis] for axis in axes],
                                        band_um=request.preposition_band_um,
                                        hold_samples=request.preposition_hold_samples,
                                        max_samples=request.preposition_max_samples)
        lease = self._enter(request.lease, "loop/run")
        self._last_owner = lease.owner
        try:
            self._stream_result(query, keys.STAGE_LOOP_RUN, lease, lambda on_chunk: self.executor.run_colocated(
                controllers, reference, telemetry_block=request.telemetry_block, chunk_samples=request.chunk_samples,
                include_internal=request.include_internal, reset=request.reset, preposition=preposition,
                on_chunk=on_chunk, cancelled=lambda: lease.aborted))
        finally:
            self.leases.leave(lease)

    def _on_loop_open(self, query: zenoh.Query) -> None:
        request = self._json_request(query, LoopOpenRequest)
        lease = self._enter(request.lease, "loop/remote")
        if lease.aborted:
            self.leases.leave(lease)
            raise RequestError("aborted", "loop/open: the run holding this lease was aborted")
        try:
            loop, measured = self.executor.open_remote(request.axes, watchdog_ms=request.watchdog_ms, reset=request.reset)
        except Busy as error:
            self.leases.leave(lease)
            raise RequestError("busy", str(error)) from None
        except ValueError as error:
            self.leases.leave(lease)
            raise RequestError("invalid", str(error), field="axes") from None
        self._loop_lease = lease
        self._last_owner = lease.owner
        self._frame_row = None
        self._step_frames = _StepFrames(loop.token, self.driver.info.axes, request.axes)
        reply = LoopOpenReply(
            loop=loop.token, axes=request.axes, watchdog_ms=loop.watchdog_s * 1000.0,
            measured={axis: float(measured[self.driver.info.axes.index(axis)]) for axis in request.axes},
        )
        self._reply_json(query, keys.STAGE_LOOP_OPEN, reply)

    def _on_step_query(self, query: zenoh.Query) -> None:
        """Zenoh's callback for ``loop/step``, the hot path of the remote placement.

        Once the loop's layout is learnt (_StepFrames) and the executor's compiled row has
        taken it (:meth:`Executor.frame_stepper`), a step is one kernel call from the
        request's bytes to the reply's: check, clamp, apply, record, count. This runs in
        Zenoh's thread after it has waited for the step, its caches cold, where each Python
        call costs about a microsecond: so the path is written out here, one frame and five
        calls. Whatever the kernel declines (the first step, another layout, a closed loop, a
        non-finite command, a full buffer) is :meth:`_on_loop_step` under :func:`rpc.handle`,
        which does it or reports why not. The loop's lease is renewed by the watchdog thread,
        which sees the steps counted.
        """
        row = self._frame_row
        payload = query.payload
        if row is not None and payload is not None:
            reply = bytearray(self._frame_reply)  # one per step: two steps sent at once cannot mix their replies
            try:
                status = row.frame_step(payload.to_bytes(), reply)
            except Exception as error:  # a bug: reported as rpc.handle reports one
                rpc.handle(query, self._step_key_name, functools.partial(_reraise, error))
                return
            if status == STEP_OK:
                query.reply(self._step_key, reply, encoding=BINARY)
                query.drop()
                return
            if status == STEP_CLAMPED:
                query.reply(self._step_key, reply, encoding=BINARY)
                query.drop()
                self.executor.note_clamped(self._step_frames.token)
                return
        rpc.handle(query, self._step_key_name, self._on_loop_step)

    def _on_loop_step(self, query: zenoh.Query) -> None:
        """A ``loop/step`` the compiled path declined (see :meth:`_on_step_query`)."""
        payload = query.payload
        payload = payload.to_bytes() if payload is not None else b""
        query.reply(self._step_key, self._step_in_full(payload, self._step_frames), encoding=BINARY)
        if self._loop_lease is not None:
            self.leases.renew(self._loop_lease)

    def _step_in_full(self, payload: bytes, layout: _StepFrames | None) -> bytes:
        """A step the compiled path declined: any valid frame (read with struct in the learnt
        layout, else decoded in full), through :meth:`Executor.step_remote`, which also raises
        the errors of a wrong token, a closed or faulted loop, a missing axis."""
        commands = layout.read(payload) if layout is not None else None
        if commands is None:
            try:
                frame = frames.decode(payload)
                token = frame.header["loop"]
                commands = {name.split(".")[0]: float(values[0]) for name, values in frame.columns.items() if name.endswith(".command")}
            except (frames.FrameError, KeyError, AttributeError, IndexError, TypeError) as error:
                raise RequestError("invalid", f"payload: a one-row frame with header 'loop' and the loop's command columns is required ({error})",
                                   field="payload") from None
            if frame.n_samples != 1:  # one step is one sample: a second row would be dropped unplayed
                raise RequestError("invalid", f"payload: a step frame has exactly one row; this one has {frame.n_samples}",
                                   field="payload", limit=1)
            if layout is not None and layout.token == token:
                layout.learn(payload, frame)
                if layout.hot_prefix is not None and self._frame_row is None:
                    row = self.executor.frame_stepper(token, layout.hot_prefix)
                    if row is not None:
                        self._frame_reply = layout.reply_template
                        self._frame_row = row
        else:
            token = layout.token
        try:
            measured = self.executor.step_remote(token, commands)
        except KeyError as error:
            raise RequestError("not_found", str(error.args[0]), field="loop") from None
        except Faulted as error:
            raise RequestError("watchdog" if "watchdog" in str(error) else "fault", str(error)) from None
        except Aborted as error:
            raise RequestError("aborted", str(error)) from None
        except ValueError as error:
            raise RequestError("invalid", str(error), field="payload") from None
        if layout is not None and layout.token == token:
            return layout.reply(measured)
        columns = {f"{axis}.measured": measured[i : i + 1] for i, axis in enumerate(self.driver.info.axes)}
        return frames.encode(columns, header={"loop": token})

    def _on_loop_close(self, query: zenoh.Query) -> None:
        request = self._json_request(query, LoopCloseRequest)
        try:
            outcome, columns = self.executor.close_remote(request.loop)
        except KeyError as error:
            # A wrong token must not end the lease of the loop that is open.
            raise RequestError("not_found", str(error.args[0]), field="loop") from None
        self._frame_row = None
        lease = self._loop_lease
        if lease is not None:
            self.leases.leave(lease)
            self._loop_lease = None
        summary = LoopSummary(**outcome.__dict__).model_dump()
        query.reply(keys.stage(self.stage_id, keys.STAGE_LOOP_CLOSE),
                    frames.encode(columns, header={"final": True, "summary": summary}), encoding=BINARY)

    def _on_last_record(self, query: zenoh.Query) -> None:
        """The last loop's record so far (docs/stage-protocol.md): what a dead holder never received."""
        columns = self.executor.last_record_columns()
        n_samples = len(next(iter(columns.values()))) if columns else 0
        header = {"owner": self._last_owner, "n_samples": n_samples, "running": self.executor.state != "idle"}
        query.reply(keys.stage(self.stage_id, keys.STAGE_LAST_RECORD), frames.encode(columns, header=header),
                    encoding=BINARY)

    def _on_abort(self, query: zenoh.Query) -> None:
        # The lease first: an operation of its holder that has not begun yet begins aborted.
        self.leases.abort_current()
        request = self._json_request(query, AbortRequest)
        if request.safe:  # STOP: also an idle stage ramps from what it holds to its safe state
            was_running = self.executor.halt("halt (STOP) requested over the bus")
        else:
            was_running = self.executor.abort("abort requested over the bus")
        self.executor.clear_fault()
        query.reply(keys.stage(self.stage_id, keys.STAGE_ABORT), json.dumps({"aborted": was_running}), encoding=JSON)


def _holder_gone(lease: Lease, alive_key: str) -> str:
    """The reason of an abort because the lease holder went away."""
    return f"the lease holder {lease.owner!r} went away (liveliness {alive_key} withdrawn)"
