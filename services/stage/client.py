"""Client side of the stage protocol: what the backend, the control service and tests use."""

from __future__ import annotations

import json
import struct
import threading
import time
from dataclasses import dataclass
from typing import Any, Callable, Iterator, Mapping

import numpy as np
import zenoh

from piezolab.control import Controller, controller_from_json
from piezolab.control.compiled import (CLIENT_DONE, CLIENT_FAULT, CompiledRemoteClient, CompiledStepper, compiled_form,
                                       warm_up_client)
from piezolab.control.tracking import LoopRows, PrePositioner, begin_hold
from services.bus import frames, keys
from services.bus.rpc import RemoteError, error_from
from services.bus.messages import (
    AbortRequest, AcquireRequest, ErrorReply, LeaseReply, LoopCloseRequest, LoopOpenReply, LoopOpenRequest,
    LoopRunRequest, LoopSummary, PlaybackRequest, ReleaseRequest, StageInfo, StageStatus,
)

JSON = zenoh.Encoding.APPLICATION_JSON
BINARY = zenoh.Encoding.APPLICATION_OCTET_STREAM
# on_chunk(columns, start_index): a recorded chunk, as it arrives.
ChunkSink = Callable[[dict[str, np.ndarray], int], None]
# Every chunk of a playback is a reply on the same key: keep them all.
ALL_REPLIES = zenoh.ConsolidationMode.NONE
# run_remote_loop hands its rows to on_chunk in blocks of this many.
REMOTE_CHUNK_SAMPLES = 1000
# How often a long operation's reply wait looks at whether the stage is still there.
REPLY_POLL_S = 0.002
# A stage stopped mid-loop sends the rest of its record, and the withdrawal of its token can
# overtake those frames (Zenoh sends declarations ahead of data): a watched operation keeps
# draining after the withdrawal and says the stage went away once nothing came for this long.
GONE_GRACE_S = 0.25
# A step's error codes that mean the stage has ended the loop (its record is still there to close).
LOOP_ENDED_BY_STAGE = ("aborted", "fault", "watchdog")


class StageError(RemoteError):
    """An error reply from a stage (or no reply at all)."""


@dataclass(frozen=True)
class Recording:
    """What a playback or closed loop returned: whole columns and the stage's summary."""

    columns: dict[str, np.ndarray]
    summary: LoopSummary


def _session_of(reply: zenoh.Reply) -> Any:
    """The Zenoh id of the session that sent ``reply`` (its queryables differ per topic; the session does not)."""
    replier = reply.replier_id
    return None if replier is None else replier.zid


def second_replier(key: str, first: Any, other: Any) -> ErrorReply:
    """The error of a query answered by a replier other than the stage's (loud: never use its answer)."""
    return ErrorReply(code="internal", message=f"{key}: answered by two repliers ({first} and {other}); another "
                      "session declares a queryable on this stage's key, so the answer cannot be trusted")


def not_the_stage(key: str, replier: Any, owners: set[str]) -> ErrorReply:
    """The error of a query answered by a session that does not hold the stage's session token."""
    held = f"the stage's session is {', '.join(sorted(owners))}" if owners else "no session holds the stage's token"
    return ErrorReply(code="internal", message=f"{key}: answered by session {replier}, which is not the stage ({held}: "
                      f"liveliness token {key.rsplit('/', 1)[0]}/…/{keys.STAGE_SESSION}/<zid>); the answer cannot be trusted")


def list_stages(session: zenoh.Session, timeout_s: float = 2.0) -> list[str]:
    """Ids of the stages whose liveliness token is on the bus."""
    replies = session.liveliness().get(keys.all_stages(keys.STAGE_ALIVE), timeout=timeout_s)
    return sorted({keys.stage_id_from_key(str(reply.ok.key_expr)) for reply in replies if reply.ok is not None})


class StageClient:
    """Talks to stage ``stage_id`` over ``session``."""

    def __init__(self, session: zenoh.Session, stage_id: str, *, timeout_s: float = 10.0) -> None:
        self.session = session
        self.stage_id = keys.check_id(stage_id)
        self.timeout_s = timeout_s
        self.last_replier: Any = None  # the Zenoh id of the session that answered the last query
        self._stage_sessions: set[str] | None = None  # Zenoh ids holding the stage's session token, when known

    def _key(self, topic: str) -> str:
        return keys.stage(self.stage_id, topic)

    def _owners(self) -> set[str]:
        replies = self.session.liveliness().get(keys.stage(self.stage_id, f"{keys.STAGE_SESSION}/*"),
                                                timeout=min(self.timeout_s, 2.0))
        return {str(reply.ok.key_expr).rsplit("/", 1)[1] for reply in replies if reply.ok is not None}

    def _check_replier(self, topic: str, replier: Any) -> None:
        """Only the session holding the stage's session token (docs/stage-protocol.md §3) answers for it.

        Its id is asked once and again only when a reply comes from another session (a stage
        that restarted has a new one); two holders at once are refused like two repliers.
        """
        if replier is None:  # a queryable of our own session: no other party involved
            return
        if self._stage_sessions is None or str(replier) not in self._stage_sessions:
            self._stage_sessions = self._owners()
        if len(self._stage_sessions) > 1:
            raise StageError(second_replier(self._key(keys.STAGE_SESSION), *sorted(self._stage_sessions)[:2]))
        if str(replier) not in self._stage_sessions:
            raise StageError(not_the_stage(self._key(topic), replier, self._stage_sessions))

    def _replies(self, topic: str, payload: bytes, encoding: zenoh.Encoding, timeout_s: float) -> Iterator[zenoh.Sample]:
        """The replies of one query, all from one replier: a second one answering on the stage's key
        (a stray or hostile queryable) fails the operation rather than mixing its answers in."""
        got_any = False
        self.last_replier = None
        for reply in self.session.get(self._key(topic), payload=payload, encoding=encoding, timeout=timeout_s,
                                      consolidation=ALL_REPLIES):
            got_any = True
            replier = _session_of(reply)
            if self.last_replier is None:
                self._check_replier(topic, replier)
                self.last_replier = replier
            elif replier != self.last_replier:
                raise StageError(second_replier(self._key(topic), self.last_replier, replier))
            if reply.ok is None:
                raise StageError(error_from(reply.err.payload.to_bytes()))
            yield reply.ok
        if not got_any:
            raise StageError(ErrorReply(code="not_found", message=f"stage {self.stage_id!r} did not answer {topic} within {timeout_s} s"))

    def _watched_replies(self, topic: str, payload: bytes, encoding: zenoh.Encoding,
                         timeout_s: float) -> Iterator[zenoh.Sample]:
        """:meth:`_replies` of a long operation that ends at once if the stage leaves the bus (its liveliness
        token goes), rather than at the timeout (minutes for a long record)."""
        gone = threading.Event()
        watch = self.session.liveliness().declare_subscriber(
            self._key(keys.STAGE_ALIVE), lambda sample: gone.set() if sample.kind == zenoh.SampleKind.DELETE else None,
            history=True)
        handler = self.session.get(self._key(topic), payload=payload, encoding=encoding, timeout=timeout_s,
                                   consolidation=ALL_REPLIES)
        got_any = False
        self.last_replier = None
        gone_at = None
        try:
            while True:
                try:
                    reply = handler.try_recv()
                except zenoh.ZError:  # the query is over
                    break
                if reply is None:
                    if gone.is_set() and gone_at is None:
                        gone_at = time.monotonic()
                    if gone_at is not None and time.monotonic() - gone_at > GONE_GRACE_S:
                        raise StageError(ErrorReply(code="not_found", message=f"stage {self.stage_id!r} went away "
                                                    f"during {topic} (its liveliness token was withdrawn)"))
                    time.sleep(REPLY_POLL_S)
                    continue
                if gone_at is not None:  # still coming after the withdrawal: keep draining
                    gone_at = time.monotonic()
                replier = _session_of(reply)
                if not got_any:
                    self._check_replier(topic, replier)
                    self.last_replier = replier
                elif replier != self.last_replier:
                    raise StageError(second_replier(self._key(topic), self.last_replier, replier))
                got_any = True
                if reply.ok is None:
                    raise StageError(error_from(reply.err.payload.to_bytes()))
                yield reply.ok
        finally:
            watch.undeclare()
        if not got_any:
            raise StageError(ErrorReply(code="not_found", message=f"stage {self.stage_id!r} did not answer {topic} within {timeout_s} s"))

    def _json(self, topic: str, request: Any = None, model: type | None = None) -> Any:
        payload = request.model_dump_json(exclude_none=True).encode() if request is not None else b"{}"
        # Every reply is read (not just the first), so that a second replier is noticed.
        samples = list(self._replies(topic, payload, JSON, self.timeout_s))
        if len(samples) != 1:
            raise StageError(ErrorReply(code="internal", message=f"{topic}: {len(samples)} replies to one request; "
                                        "a stage answers once"))
        data = samples[0].payload.to_bytes()
        return model.model_validate_json(data) if model else json.loads(data)

    # -- simple queries -------------------------------------------------------------
    def info(self) -> StageInfo:
        return self._json(keys.STAGE_INFO, None, StageInfo)

    def status(self) -> StageStatus:
        return self._json(keys.STAGE_STATUS, None, StageStatus)

    def acquire(self, owner: str, ttl_s: float = 30.0, lease: str | None = None,
                owner_alive: str | None = None) -> LeaseReply:
        """A lease of the stage (``lease``: renew the one held, by its token); with ``owner_alive`` (the
        caller's liveliness key) the lease ends, and what runs under it stops safely, as soon as that
        token goes."""
        return self._json(keys.STAGE_ACQUIRE, AcquireRequest(owner=owner, ttl_s=ttl_s, lease=lease,
                                                             owner_alive=owner_alive), LeaseReply)

    def release(self, lease: str) -> None:
        self._json(keys.STAGE_RELEASE, ReleaseRequest(lease=lease))

    def abort(self, *, safe: bool = False) -> bool:
        """Abort what runs (safe state); with ``safe`` (STOP) an idle stage holding a command ramps to safe too."""
        return bool(self._json(keys.STAGE_ABORT, AbortRequest(safe=True) if safe else None)["aborted"])

    def last_record(self) -> frames.Frame:
        """The last loop's record as the stage kept it (header: ``owner``, ``n_samples``, ``running``)."""
        sample = next(iter(self._replies(keys.STAGE_LAST_RECORD, b"{}", JSON, self.timeout_s)))
        return frames.decode(sample.payload.to_bytes())

    # -- streamed operations -----------------------------------------------------------
    def _recording(self, topic: str, payload: bytes, n_samples: int, on_chunk: ChunkSink | None = None) -> Recording:
        # Allow ~10 s plus 1 s per 10 000 samples: a real stage plays in real time (30 kHz:
        # 3.3 s per 100 000 samples), so a long playback is not a dead stage.
        timeout_s = self.timeout_s + n_samples / 10_000
        received = []
        try:
            for sample in self._watched_replies(topic, payload, BINARY, timeout_s):
                frame = frames.decode(sample.payload.to_bytes())
                received.append(frame)
                if on_chunk is not None and frame.n_samples:
                    on_chunk(frame.columns, frame.start_index)  # as it arrives: run logs are written while the run goes
            final = [frame for frame in received if frame.header.get("final")]
            if not final:
                raise StageError(ErrorReply(code="internal", message=f"{topic}: the stage's reply ended without a final "
                                            "frame"))
        except StageError as error:
            # The stage went (or failed) before its final frame: what it sent is all there is of
            # the record, and the caller keeps it (services/control/runner.py stores it).
            data = [frame for frame in received if frame.n_samples]
            error.partial = frames.concatenate(data) if data else None
            raise
        summary = LoopSummary.model_validate(final[0].header["summary"])
        return Recording(frames.concatenate([frame for frame in received if frame.n_samples]), summary)

    def playback(self, commands: Mapping[str, np.ndarray], *, lease: str | None = None, chunk_samples: int = 65536,
                 include_internal: bool = True, reset: bool = False, on_chunk: ChunkSink | None = None) -> Recording:
        """Play per-axis command waveforms (V); return the recorded columns.

        ``on_chunk(columns, start_index)`` is called with each recorded chunk as it arrives.
        """
        request = PlaybackRequest(lease=lease, chunk_samples=chunk_samples, include_internal=include_internal, reset=reset)
        columns = {f"{axis}.command": np.asarray(values, dtype=np.float64) for axis, values in commands.items()}
        payload = frames.encode(columns, header=request.model_dump(exclude_none=True))
        return self._recording(keys.STAGE_PLAYBACK, payload, len(next(iter(columns.values()))), on_chunk)

    def run_colocated(self, controllers: Mapping[str, Controller | dict], reference: Mapping[str, np.ndarray], *,
                      lease: str | None = None, telemetry_block: int = 30, include_internal: bool = True,
                      reset: bool = False, preposition: Mapping[str, float] | None = None,
                      preposition_band_um: float = 0.01, preposition_hold_samples: int = 30,
                      preposition_max_samples: int = 15_000, chunk_samples: int = 65536,
                      on_chunk: ChunkSink | None = None) -> Recording:
        """Hand serialised controllers and references (µm) to the stage's executor (co-located placement).

        ``preposition``: per axis, the set-point to settle at before the reference starts.
        ``on_chunk(columns, start_index)`` is called with each recorded chunk as it arrives.
        """
        specs = {axis: c if isinstance(c, dict) else c.to_json() for axis, c in controllers.items()}
        request = LoopRunRequest(lease=lease, controllers=specs, telemetry_block=telemetry_block,
                                 include_internal=include_internal, reset=reset,
                                 preposition=dict(preposition) if preposition is not None else None,
                                 preposition_band_um=preposition_band_um,
                                 preposition_hold_samples=preposition_hold_samples,
                                 preposition_max_samples=preposition_max_samples, chunk_samples=chunk_samples)
        columns = {f"{axis}.reference": np.asarray(values, dtype=np.float64) for axis, values in reference.items()}
        payload = frames.encode(columns, header=request.model_dump(exclude_none=True))
        return self._recording(keys.STAGE_LOOP_RUN, payload, len(next(iter(columns.values()))), on_chunk)

    def open_loop(self, axes: list[str], *, lease: str | None = None, watchdog_ms: float | None = None,
                  reset: bool = False) -> "RemoteLoop":
        """Open a lockstep loop (remote placement)."""
        reply = self._json(keys.STAGE_LOOP_OPEN, LoopOpenRequest(lease=lease, axes=axes, watchdog_ms=watchdog_ms, reset=reset),
                           LoopOpenReply)
        return RemoteLoop(self, reply)


class RemoteLoop:
    """A lockstep loop: ``step(u)`` applies u(k) and returns y(k+1), one message each.

    All step requests of a loop share one frame layout (header ``{"loop": token}``, one
    row, the loop axes' command columns), and so do the stage's replies: the request's
    bytes up to the data are encoded once, and a reply with the bytes the first one had is
    read without decoding its JSON again (docs/stage-protocol.md §13 is unchanged).

    A step waits for the stage's reply only, not for the end of the query that follows it:
    the querier does not consolidate (there is one replier), so a reply is handed over as it
    arrives. :meth:`send_values` / :meth:`receive_values` take plain tuples of the loop
    axes' values in loop order; :meth:`step`, :meth:`send` and :meth:`receive` the same
    with dicts by axis. The compiled client (:func:`run_remote_loop`) sends
    :attr:`request_prefix` and the values itself on :attr:`querier` and reads the bytes
    :meth:`wait_reply` gives.
    """

    def __init__(self, client: StageClient, opened: LoopOpenReply) -> None:
        self.client = client
        self.replier = client.last_replier  # the stage session that opened the loop: only its step replies count
        self.token = opened.loop
        self.axes = opened.axes
        self.measured = opened.measured
        self._querier = client.session.declare_querier(client._key(keys.STAGE_LOOP_STEP), timeout=client.timeout_s,
                                                       consolidation=ALL_REPLIES)
        names = [f"{axis}.command" for axis in self.axes]
        template = frames.encode({name: np.zeros(1) for name in names}, header={"loop": self.token})
        self._request_prefix = frames.row_prefix(template, len(names))
        self._request_values = struct.Struct(f"<{len(names)}d")
        self._reply_prefix = b""
        self._reply_length = -1  # no reply layout learnt yet
        self._reply_data_offset = 0
        self._reply_names: list[str] = []  # the reply's axes, in its order
        self._reply_all_values: struct.Struct | None = None
        self._reply_loop_values: struct.Struct | None = None  # unpacks the loop axes' values only

    @property
    def measured_values(self) -> tuple[float, ...]:
        """The last y per loop axis, in loop order."""
        return tuple(self.measured[axis] for axis in self.axes)

    def step(self, commands: Mapping[str, float]) -> dict[str, float]:
        return self.receive(self.send(commands))

    def send(self, commands: Mapping[str, float]) -> Any:
        """Send u(k) (per loop axis); return the pending reply for :meth:`receive`.

        Between the two, the caller may do its bookkeeping while the step is on the wire:
        a pause between receiving y(k+1) and sending u(k+1) lets both ends' network threads
        go idle, and waking them costs more than the pause.
        """
        return self.send_values([commands[axis] for axis in self.axes])

    def send_values(self, values) -> Any:
        """:meth:`send` with u(k) of the loop axes in loop order."""
        return self._querier.get(payload=self._request_prefix + self._request_values.pack(*values), encoding=BINARY)

    def receive(self, pending: Any) -> dict[str, float]:
        """Wait for the reply of :meth:`send`: y(k+1) per stage axis."""
        payload = self.wait_reply(pending)
        if self._is_learnt(payload):
            values = self._reply_all_values.unpack_from(payload, self._reply_data_offset)
            self.measured = dict(zip(self._reply_names, values))
        else:
            self.measured = self._decode_reply(payload)
        return self.measured

    def receive_values(self, pending: Any) -> tuple[float, ...]:
        """:meth:`receive` giving y(k+1) of the loop axes only, in loop order (``measured`` is not updated)."""
        payload = self.wait_reply(pending)
        if self._is_learnt(payload):
            return self._reply_loop_values.unpack_from(payload, self._reply_data_offset)
        measured = self._decode_reply(payload)
        return tuple(measured[axis] for axis in self.axes)

    def wait_reply(self, pending: Any) -> bytes:
        """The bytes of the reply to a step sent on :attr:`querier` (raises the stage's error)."""
        try:
            reply = pending.recv()
        except zenoh.ZError:  # the query ended without a reply (it timed out)
            raise StageError(ErrorReply(code="not_found", message="loop/step: no reply from the stage")) from None
        if _session_of(reply) != self.replier:
            raise StageError(second_replier(self.client._key(keys.STAGE_LOOP_STEP), self.replier, _session_of(reply)))
        sample = reply.ok
        if sample is None:
            raise StageError(error_from(reply.err.payload.to_bytes()))
        return sample.payload.to_bytes()

    def _is_learnt(self, payload: bytes) -> bool:
        return len(payload) == self._reply_length and payload.startswith(self._reply_prefix)

    @property
    def request_prefix(self) -> bytes:
        """Every step request's bytes up to its data (the loop axes' u(k), float64, loop order)."""
        return self._request_prefix

    def read_reply(self, payload: bytes) -> tuple[tuple[float, ...], tuple[bytes, int, list[int]] | None]:
        """y(k+1) of the loop axes from a reply in any layout, and the learnt layout, if any:
        (its bytes up to the data, its length, the float64 word of each loop axis' y)."""
        measured = self._decode_reply(payload)
        values = tuple(measured[axis] for axis in self.axes)
        if self._reply_length < 0:
            return values, None
        first = self._reply_data_offset // 8
        return values, (self._reply_prefix, self._reply_length, [first + self._reply_names.index(a) for a in self.axes])

    @property
    def querier(self) -> Any:
        return self._querier

    def _decode_reply(self, payload: bytes) -> dict[str, float]:
        frame = frames.decode(payload)
        measured = {name.split(".")[0]: float(values[0]) for name, values in frame.columns.items()}
        names = [name.split(".")[0] for name in frame.columns]
        if frame.n_samples == 1 and frame.start_index == 0 and set(self.axes) <= set(names):
            # The layout of every later reply: keep its bytes up to the data, and read the loop
            # axes' values in loop order (pad bytes "8x" skip the other axes').
            order = [names.index(axis) for axis in self.axes]
            if order == sorted(order):
                self._reply_names = names
                self._reply_all_values = struct.Struct(f"<{len(names)}d")
                self._reply_loop_values = struct.Struct("<" + "".join("d" if name in self.axes else "8x" for name in names))
                self._reply_length = len(payload)
                self._reply_prefix = frames.row_prefix(payload, len(names))
                self._reply_data_offset = len(self._reply_prefix)
        return measured

    def close(self) -> Recording:
        self._querier.undeclare()
        payload = LoopCloseRequest(loop=self.token).model_dump_json().encode()
        received = [frames.decode(s.payload.to_bytes()) for s in self.client._replies(keys.STAGE_LOOP_CLOSE, payload, JSON, self.client.timeout_s)]
        return Recording(received[0].columns, LoopSummary.model_validate(received[0].header["summary"]))


def run_remote_loop(client: StageClient, controllers: Mapping[str, Controller | dict], reference: Mapping[str, np.ndarray], *,
                    lease: str | None = None, watchdog_ms: float | None = None, reset: bool = False,
                    preposition: Mapping[str, float] | None = None, preposition_band_um: float = 0.01,
                    preposition_hold_samples: int = 30, preposition_max_samples: int = 15_000,
                    on_chunk: Callable[[dict[str, np.ndarray], int], None] | None = None) -> Recording:
    """Close the loop over the bus, one message per sample (remote placement).

    The controllers (and the pre-positioning state machine) run here; the stage applies
    each command and answers with the next measurement. Gives the same trajectory as
    :meth:`StageClient.run_colocated`, bit for bit on a deterministic plant. When every
    controller has a compiled form, a step here is one kernel call from the reply's bytes
    to the next request's (:class:`~piezolab.control.compiled.CompiledRemoteClient`, the
    co-located loop's row logic); otherwise the controllers are stepped from Python
    (:class:`~piezolab.control.compiled.CompiledStepper` for those with a compiled form).

    ``on_chunk(columns, start)`` is called every :data:`REMOTE_CHUNK_SAMPLES` rows while the
    loop runs, and once more with the rest, with ``<axis>.command``, ``<axis>.measured``
    and ``<axis>.reference`` of the rows recorded since the last call (row k: u(k) as
    sent, y(k) as received, r(k) used), ``start`` being the first row's index.

    A controller's fault (an :class:`ArithmeticError`) aborts the loop — the stage goes to
    its safe state — and is raised here.
    """
    loops = {axis: controller_from_json(c) if isinstance(c, dict) else c for axis, c in controllers.items()}
    stage_axes = [axis.name for axis in client.info().axes]
    axes = [axis for axis in stage_axes if axis in loops]  # the executor's order
    references = np.column_stack([np.asarray(reference[axis], dtype=np.float64) for axis in axes])
    prepositioner = (PrePositioner([float(preposition[axis]) for axis in axes], band_um=preposition_band_um,
                                   hold_samples=preposition_hold_samples, max_samples=preposition_max_samples)
                     if preposition is not None else None)
    if prepositioner is not None:
        for axis in axes:
            begin_hold(loops[axis])
    forms = [compiled_form(loops[axis]) for axis in axes]
    compiled = all(form is not None for form in forms)
    if compiled:
        warm_up_client()  # compiled before the loop opens (~25 s on a cold cache: the stage's watchdog would fire)
    loop = client.open_loop(axes, lease=lease, watchdog_ms=watchdog_ms, reset=reset)
    book = _RemoteRows(axes, on_chunk)
    ended: StageError | None = None
    try:
        if compiled:
            _run_compiled_client(loop, forms, references, prepositioner, book)
        else:
            _run_python_client(loop, [loops[axis] for axis in axes], references, prepositioner, book)
    except ArithmeticError:
        # A controller's fault (piezolab.control.base.Controller: a non-finite y or r, NaN from its arithmetic):
        # the loop ends and the stage goes to its safe state, as a co-located loop's controller fault does.
        client.abort()
        raise
    except StageError as error:
        # The stage ended the loop (an abort, its watchdog, a fault). Its record and summary
        # come with the close: an abort returns them; a fault is raised with them attached.
        if error.code not in LOOP_ENDED_BY_STAGE:
            raise
        ended = error if error.code != "aborted" else None
    finally:
        recording = loop.close()
        book.hand_out(min(book.rows, recording.summary.n_samples))
    recording = _with_client_rows(recording, axes, book, prepositioner)
    if ended is not None:
        ended.recording = recording  # what the loop recorded before the fault: kept by the caller
        raise ended
    return recording


def _with_client_rows(recording: Recording, axes: list[str], book: "_RemoteRows",
                      prepositioner: PrePositioner | None) -> Recording:
    """The stage's record with the reference the client used, and the client's pre-positioning."""
    columns = dict(recording.columns)
    for i, axis in enumerate(axes):
        columns[f"{axis}.reference"] = book.column(i, 0, recording.summary.n_samples)
    summary = recording.summary.model_copy(update={
        "preposition_samples": prepositioner.samples if prepositioner else 0,
        "preposition_state": prepositioner.state if prepositioner else "none"})
    return Recording(columns, summary)


class _RemoteRows:
    """The remote loop's rows as the client sees them: r(k) used, u(k) sent, y(k) received, per loop axis.

    ``record`` is (3 n, capacity): rows c, n + c, 2n + c for loop axis c, filled up to
    :attr:`rows` by the runner; :meth:`hand_out` gives ``on_chunk`` what it has not had.
    """

    def __init__(self, axes: list[str], on_chunk: ChunkSink | None) -> None:
        self.axes = axes
        self.on_chunk = on_chunk
        self.record = np.zeros((3 * len(axes), 0))
        self.rows = 0
        self.handed = 0

    def column(self, i: int, start: int, stop: int, kind: int = 0) -> np.ndarray:
        return self.record[kind * len(self.axes) + i, start:stop].copy()

    def hand_out(self, stop: int) -> None:
        if self.on_chunk is None or stop <= self.handed:
            return
        columns = {}
        for i, axis in enumerate(self.axes):
            columns[f"{axis}.command"] = self.column(i, self.handed, stop, 1)
            columns[f"{axis}.measured"] = self.column(i, self.handed, stop, 2)
            columns[f"{axis}.reference"] = self.column(i, self.handed, stop, 0)
        start, self.handed = self.handed, stop
        self.on_chunk(columns, start)


def _run_compiled_client(loop: RemoteLoop, forms: list, references: np.ndarray,
                         prepositioner: PrePositioner | None, book: _RemoteRows) -> None:
    """The remote loop with every controller compiled: per step one kernel call, then the query and its reply."""
    runner = CompiledRemoteClient(forms, references, loop.measured_values, loop.request_prefix, preposition=prepositioner)
    book.record = runner.record
    get, request = loop.querier.get, runner.request
    step, replier = runner.step, loop.replier
    payload = b""  # y(0) came with the loop's opening: runner.ys holds it
    try:
        while True:
            rows = step(payload)  # y(k) from the reply's bytes, u(k) into the request's, the row recorded
            if rows <= 0:
                if rows == CLIENT_DONE:
                    break
                if rows == CLIENT_FAULT:
                    raise FloatingPointError(runner.fault_message())
                measured, layout = loop.read_reply(payload)  # CLIENT_LAYOUT: the first reply, or another layout
                runner.ys[:] = measured
                if layout is not None:
                    runner.learn_reply(*layout)
                    step = runner.step
                payload = b""
                continue
            if rows - book.handed > REMOTE_CHUNK_SAMPLES:
                book.rows = rows
                book.hand_out(rows - 1)  # the last row's u(k) is not sent yet: the stage may never apply it
            # RemoteLoop.wait_reply written out (one Python call less per step)
            try:
                reply = get(payload=request, encoding=BINARY).recv()
            except zenoh.ZError:  # the query ended without a reply (it timed out)
                raise StageError(ErrorReply(code="not_found", message="loop/step: no reply from the stage")) from None
            if _session_of(reply) != replier:
                raise StageError(second_replier(loop.client._key(keys.STAGE_LOOP_STEP), replier, _session_of(reply)))
            sample = reply.ok
            if sample is None:
                raise StageError(error_from(reply.err.payload.to_bytes()))
            payload = sample.payload.to_bytes()
    finally:
        book.rows = runner.rows
        runner.sync_preposition()


def _run_python_client(loop: RemoteLoop, controllers: list, references: np.ndarray,
                       prepositioner: PrePositioner | None, book: _RemoteRows) -> None:
    """The remote loop with a controller stepped from Python (the compound controller): the same rows (:class:`LoopRows`)."""
    n_samples, n_axes = references.shape
    rows = LoopRows([CompiledStepper.of(controller) or controller for controller in controllers], references,
                    prepositioner)
    extra = prepositioner.max_samples + 1 if prepositioner is not None else 0
    book.record = record = np.zeros((3 * n_axes, n_samples + extra))
    measured = loop.measured_values
    row = 0
    while not rows.done:
        targets, commands = rows.commands(measured)
        pending = loop.send_values(tuple(commands))
        record[:, row] = (*targets, *commands, *measured)  # while the step is on the wire
        row += 1
        book.rows = row
        if row - book.handed > REMOTE_CHUNK_SAMPLES:
            book.hand_out(row - 1)  # the last row's u(k) may not reach the stage (hand out what it applied)
        measured = loop.receive_values(pending)
        rows.advance()
