"""Client side of the stage protocol: what the backend, the control service and tests use."""

from __future__ import annotations

import json
import struct
from dataclasses import dataclass
from typing import Any, Callable, Iterator, Mapping

import numpy as np
import zenoh

from piezolab.control import Controller, controller_from_json
from piezolab.control.compiled import CompiledStepper
from piezolab.control.tracking import PrePositioner, begin_hold, begin_reference
from services.bus import frames, keys
from services.bus.rpc import RemoteError, error_from
from services.bus.messages import (
    AcquireRequest, ErrorReply, LeaseReply, LoopCloseRequest, LoopOpenReply, LoopOpenRequest,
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


class StageError(RemoteError):
    """An error reply from a stage (or no reply at all)."""


@dataclass(frozen=True)
class Recording:
    """What a playback or closed loop returned: whole columns and the stage's summary."""

    columns: dict[str, np.ndarray]
    summary: LoopSummary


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

    def _key(self, topic: str) -> str:
        return keys.stage(self.stage_id, topic)

    def _replies(self, topic: str, payload: bytes, encoding: zenoh.Encoding, timeout_s: float) -> Iterator[zenoh.Sample]:
        got_any = False
        for reply in self.session.get(self._key(topic), payload=payload, encoding=encoding, timeout=timeout_s,
                                      consolidation=ALL_REPLIES):
            got_any = True
            if reply.ok is None:
                raise StageError(error_from(reply.err.payload.to_bytes()))
            yield reply.ok
        if not got_any:
            raise StageError(ErrorReply(code="not_found", message=f"stage {self.stage_id!r} did not answer {topic} within {timeout_s} s"))

    def _json(self, topic: str, request: Any = None, model: type | None = None) -> Any:
        payload = request.model_dump_json(exclude_none=True).encode() if request is not None else b"{}"
        sample = next(iter(self._replies(topic, payload, JSON, self.timeout_s)))
        data = sample.payload.to_bytes()
        return model.model_validate_json(data) if model else json.loads(data)

    # -- simple queries -------------------------------------------------------------
    def info(self) -> StageInfo:
        return self._json(keys.STAGE_INFO, None, StageInfo)

    def status(self) -> StageStatus:
        return self._json(keys.STAGE_STATUS, None, StageStatus)

    def acquire(self, owner: str, ttl_s: float = 30.0) -> LeaseReply:
        return self._json(keys.STAGE_ACQUIRE, AcquireRequest(owner=owner, ttl_s=ttl_s), LeaseReply)

    def release(self, lease: str) -> None:
        self._json(keys.STAGE_RELEASE, ReleaseRequest(lease=lease))

    def abort(self) -> bool:
        return bool(self._json(keys.STAGE_ABORT)["aborted"])

    # -- streamed operations -----------------------------------------------------------
    def _recording(self, topic: str, payload: bytes, n_samples: int, on_chunk: ChunkSink | None = None) -> Recording:
        # Allow ~10 s plus 1 s per 10 000 samples: a real stage plays in real time (30 kHz:
        # 3.3 s per 100 000 samples), so a long playback is not a dead stage.
        timeout_s = self.timeout_s + n_samples / 10_000
        received = []
        for sample in self._replies(topic, payload, BINARY, timeout_s):
            frame = frames.decode(sample.payload.to_bytes())
            received.append(frame)
            if on_chunk is not None and frame.n_samples:
                on_chunk(frame.columns, frame.start_index)  # as it arrives: run logs are written while the run goes
        final = [frame for frame in received if frame.header.get("final")]
        if not final:
            raise StageError(ErrorReply(code="internal", message=f"{topic}: the stage's reply ended without a final frame"))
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
    arrives. :meth:`send_values` / :meth:`receive_values` are the hot path, with plain
    tuples of the loop axes' values in loop order; :meth:`step`, :meth:`send` and
    :meth:`receive` the same with dicts by axis.
    """

    def __init__(self, client: StageClient, opened: LoopOpenReply) -> None:
        self.client = client
        self.token = opened.loop
        self.axes = opened.axes
        self.measured = opened.measured
        self._querier = client.session.declare_querier(client._key(keys.STAGE_LOOP_STEP), timeout=client.timeout_s,
                                                       consolidation=ALL_REPLIES)
        names = [f"{axis}.command" for axis in self.axes]
        template = frames.encode({name: np.zeros(1) for name in names}, header={"loop": self.token})
        self._request_prefix = template[: len(template) - 8 * len(names)]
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
        payload = self._reply_payload(pending)
        if self._is_learnt(payload):
            values = self._reply_all_values.unpack_from(payload, self._reply_data_offset)
            self.measured = dict(zip(self._reply_names, values))
        else:
            self.measured = self._decode_reply(payload)
        return self.measured

    def receive_values(self, pending: Any) -> tuple[float, ...]:
        """:meth:`receive` giving y(k+1) of the loop axes only, in loop order (``measured`` is not updated).

        The hot path: :meth:`_reply_payload` written out (one Python call less per step)."""
        try:
            reply = pending.recv()
        except zenoh.ZError:  # the query ended without a reply (it timed out)
            raise StageError(ErrorReply(code="not_found", message="loop/step: no reply from the stage")) from None
        sample = reply.ok
        if sample is None:
            raise StageError(error_from(reply.err.payload.to_bytes()))
        payload = sample.payload.to_bytes()
        if len(payload) == self._reply_length and payload.startswith(self._reply_prefix):  # the learnt layout
            return self._reply_loop_values.unpack_from(payload, self._reply_data_offset)
        measured = self._decode_reply(payload)
        return tuple(measured[axis] for axis in self.axes)

    def _reply_payload(self, pending: Any) -> bytes:
        try:
            reply = pending.recv()
        except zenoh.ZError:  # the query ended without a reply (it timed out)
            raise StageError(ErrorReply(code="not_found", message="loop/step: no reply from the stage")) from None
        sample = reply.ok
        if sample is None:
            raise StageError(error_from(reply.err.payload.to_bytes()))
        return sample.payload.to_bytes()

    def _is_learnt(self, payload: bytes) -> bool:
        return len(payload) == self._reply_length and payload.startswith(self._reply_prefix)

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
                self._reply_prefix = payload[: len(payload) - 8 * len(names)]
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
    :meth:`StageClient.run_colocated`, bit for bit on a deterministic plant. Controllers
    with a compiled form are stepped through it (:class:`~piezolab.control.compiled.CompiledStepper`:
    the same commands, one kernel call each).

    ``on_chunk(columns, start)`` is called every :data:`REMOTE_CHUNK_SAMPLES` rows while the
    loop runs, and once more with the rest, with ``<axis>.command``, ``<axis>.measured``
    and ``<axis>.reference`` of the rows recorded since the last call (row k: u(k) as
    sent, y(k) as received, r(k) used), ``start`` being the first row's index.
    """
    loops = {axis: controller_from_json(c) if isinstance(c, dict) else c for axis, c in controllers.items()}
    stage_axes = [axis.name for axis in client.info().axes]
    axes = [axis for axis in stage_axes if axis in loops]  # the executor's order
    steppers = [CompiledStepper.of(loops[axis]) or loops[axis] for axis in axes]
    step_fns = [stepper.step for stepper in steppers]
    # The references as rows of plain floats, one tuple per sample: quick to index.
    refs = list(zip(*(np.asarray(reference[axis], dtype=np.float64).tolist() for axis in axes)))
    n_samples = len(refs)
    n_axes = len(axes)
    prepositioner = (PrePositioner([float(preposition[axis]) for axis in axes], band_um=preposition_band_um,
                                   hold_samples=preposition_hold_samples, max_samples=preposition_max_samples)
                     if preposition is not None else None)
    # Row k of the loop, one tuple per kind and sample (axes in loop order): r(k) used,
    # u(k) as sent, y(k) as received.
    used: list[tuple[float, ...]] = []
    sent: list[tuple[float, ...]] = []
    seen: list[tuple[float, ...]] = []
    handed = 0  # rows already given to on_chunk

    def column(rows: list[tuple[float, ...]], i: int, start: int, stop: int) -> np.ndarray:
        return np.array([row[i] for row in rows[start:stop]], dtype=np.float64)

    def hand_out(stop: int) -> None:
        nonlocal handed
        if on_chunk is None or stop <= handed:
            return
        columns = {}
        for i, axis in enumerate(axes):
            columns[f"{axis}.command"] = column(sent, i, handed, stop)
            columns[f"{axis}.measured"] = column(seen, i, handed, stop)
            columns[f"{axis}.reference"] = column(used, i, handed, stop)
        start, handed = handed, stop
        on_chunk(columns, start)

    holding = prepositioner is not None
    for controller in (steppers if holding else ()):
        begin_hold(controller)
    loop = client.open_loop(axes, lease=lease, watchdog_ms=watchdog_ms, reset=reset)
    rows = 0
    try:
        measured = loop.measured_values
        k = 0
        if holding and n_samples:  # pre-positioning: the controllers hold the targets
            targets = tuple(float(target) for target in prepositioner.targets)
            while not prepositioner.update(np.array(measured)):  # until settled (or timed out): then k = 0
                commands = tuple(step_fns[i](measured[i], targets[i]) for i in range(n_axes))
                pending = loop.send_values(commands)
                used.append(targets)
                sent.append(commands)
                seen.append(measured)
                rows += 1
                if rows - handed >= REMOTE_CHUNK_SAMPLES:
                    hand_out(rows)
                measured = loop.receive_values(pending)
        if n_samples:
            for controller in steppers:
                begin_reference(controller)
        # The hot loop: per sample, u(k) from y(k), send it, book-keep while it is on the wire,
        # wait for y(k+1). One axis (the common case) skips the per-axis comprehension.
        single = step_fns[0] if n_axes == 1 else None
        send, receive = loop.send_values, loop.receive_values  # bound once: no attribute look-up per step
        while k < n_samples:
            row = refs[k]
            if single is not None:
                commands = (single(measured[0], row[0]),)
            else:
                commands = tuple(step_fns[i](measured[i], row[i]) for i in range(n_axes))
            pending = send(commands)
            used.append(row)  # bookkeeping while the step is on the wire
            sent.append(commands)
            seen.append(measured)
            rows += 1
            if rows - handed >= REMOTE_CHUNK_SAMPLES:
                hand_out(rows)
            k += 1
            measured = receive(pending)
    finally:
        recording = loop.close()
        hand_out(min(rows, recording.summary.n_samples))
    columns = dict(recording.columns)
    for i, axis in enumerate(axes):
        columns[f"{axis}.reference"] = column(used, i, 0, recording.summary.n_samples)
    summary = recording.summary.model_copy(update={
        "preposition_samples": prepositioner.samples if prepositioner else 0,
        "preposition_state": prepositioner.state if prepositioner else "none"})
    return Recording(columns, summary)
