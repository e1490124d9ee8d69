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
    """

    def __init__(self, client: StageClient, opened: LoopOpenReply) -> None:
        self.client = client
        self.token = opened.loop
        self.axes = opened.axes
        self.measured = opened.measured
        self._querier = client.session.declare_querier(client._key(keys.STAGE_LOOP_STEP), timeout=client.timeout_s)
        names = [f"{axis}.command" for axis in self.axes]
        template = frames.encode({name: np.zeros(1) for name in names}, header={"loop": self.token})
        self._request_prefix = template[: len(template) - 8 * len(names)]
        self._request_values = struct.Struct(f"<{len(names)}d")
        self._reply_prefix: bytes | None = None
        self._reply_names: list[str] = []
        self._reply_values: struct.Struct | None = None

    def step(self, commands: Mapping[str, float]) -> dict[str, float]:
        return self.receive(self.send(commands))

    def send(self, commands: Mapping[str, float]) -> Any:
        """Send u(k) (per loop axis); return the pending reply for :meth:`receive`.

        Between the two, the caller may do its bookkeeping while the step is on the wire:
        a pause between receiving y(k+1) and sending u(k+1) lets both ends' network threads
        go idle, and waking them costs more than the pause.
        """
        payload = self._request_prefix + self._request_values.pack(*[commands[axis] for axis in self.axes])
        return self._querier.get(payload=payload, encoding=BINARY)

    def receive(self, pending: Any) -> dict[str, float]:
        """Wait for the reply of :meth:`send`: y(k+1) per stage axis."""
        replies = list(pending)
        if not replies:
            raise StageError(ErrorReply(code="not_found", message="loop/step: no reply from the stage"))
        reply = replies[0]
        if reply.ok is None:
            raise StageError(error_from(reply.err.payload.to_bytes()))
        payload = reply.ok.payload.to_bytes()
        prefix = self._reply_prefix
        if prefix is not None and len(payload) == len(prefix) + self._reply_values.size and payload.startswith(prefix):
            self.measured = dict(zip(self._reply_names, self._reply_values.unpack_from(payload, len(prefix))))
            return self.measured
        frame = frames.decode(payload)
        self.measured = {name.split(".")[0]: float(values[0]) for name, values in frame.columns.items()}
        if frame.n_samples == 1:  # the layout of every later reply
            self._reply_names = [name.split(".")[0] for name in frame.columns]
            self._reply_values = struct.Struct(f"<{len(self._reply_names)}d")
            self._reply_prefix = payload[: len(payload) - self._reply_values.size]
        return self.measured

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
    steppers = {axis: CompiledStepper.of(loops[axis]) or loops[axis] for axis in axes}
    refs = {axis: np.asarray(reference[axis], dtype=np.float64).tolist() for axis in axes}  # floats: quick to index
    n_samples = len(refs[axes[0]])
    prepositioner = (PrePositioner([float(preposition[axis]) for axis in axes], band_um=preposition_band_um,
                                   hold_samples=preposition_hold_samples, max_samples=preposition_max_samples)
                     if preposition is not None else None)
    used = {axis: [] for axis in axes}
    sent = {axis: [] for axis in axes}
    seen = {axis: [] for axis in axes}
    handed = 0  # rows already given to on_chunk

    def hand_out(stop: int) -> None:
        nonlocal handed
        if on_chunk is None or stop <= handed:
            return
        columns = {}
        for axis in axes:
            columns[f"{axis}.command"] = np.array(sent[axis][handed:stop])
            columns[f"{axis}.measured"] = np.array(seen[axis][handed:stop])
            columns[f"{axis}.reference"] = np.array(used[axis][handed:stop])
        start, handed = handed, stop
        on_chunk(columns, start)

    holding = prepositioner is not None
    for controller in (steppers.values() if holding else ()):
        begin_hold(controller)
    loop = client.open_loop(axes, lease=lease, watchdog_ms=watchdog_ms, reset=reset)
    rows = 0
    try:
        measured = loop.measured
        k = 0
        while k < n_samples:
            if holding and prepositioner.update(np.array([measured[axis] for axis in axes])):
                holding = False  # settled (or timed out): this instant is k = 0
            if k == 0 and not holding:
                for controller in steppers.values():
                    begin_reference(controller)
            row = ({axis: float(prepositioner.targets[i]) for i, axis in enumerate(axes)} if holding
                   else {axis: refs[axis][k] for axis in axes})
            commands = {axis: steppers[axis].step(measured[axis], row[axis]) for axis in axes}
            pending = loop.send(commands)
            for axis in axes:  # bookkeeping while the step is on the wire
                used[axis].append(row[axis])
                sent[axis].append(commands[axis])
                seen[axis].append(measured[axis])
            rows += 1
            if rows - handed >= REMOTE_CHUNK_SAMPLES:
                hand_out(rows)
            k += 0 if holding else 1
            measured = loop.receive(pending)
    finally:
        recording = loop.close()
        hand_out(min(rows, recording.summary.n_samples))
    columns = dict(recording.columns)
    for axis in axes:
        columns[f"{axis}.reference"] = np.asarray(used[axis][: recording.summary.n_samples])
    summary = recording.summary.model_copy(update={
        "preposition_samples": prepositioner.samples if prepositioner else 0,
        "preposition_state": prepositioner.state if prepositioner else "none"})
    return Recording(columns, summary)
