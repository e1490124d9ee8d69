"""A client of viser's websocket protocol without a browser: what the panel tests drive.

It speaks the wire format viser's own browser client speaks (viser/infra/_infra.py and
the client's WebsocketClientWorker.ts, viser 1.1): it offers the ``viser-v<version>``
subprotocol, announces a camera (the server counts a client as connected from its first
camera message, and only then runs GUI callbacks for it), keeps the GUI elements and scene
nodes the server sends, and sends the same ``GuiUpdateMessage`` a browser sends when a
value is edited or a button clicked.

Server to client, each websocket message is one window of messages:

    [8 bytes] size of the msgpack payload, little-endian
    [8 bytes] size of its zstd compression
    [N bytes] zstd(msgpack({"messages": [...], "binaryBufferLengths": [...], ...}))
    then each numpy buffer, 8-byte aligned from the message start; in the messages a
    buffer is a placeholder {"__binary_index": i, "dtype": "<f8"}.

Client to server, each message is plain msgpack of ``{"type": "<MessageClass>", ...fields}``.
"""

from __future__ import annotations

import socket
import threading
import urllib.parse
from collections.abc import Callable
from typing import Any

import msgspec
import numpy as np
import viser
import websockets.exceptions
import websockets.sync.client
import zstandard

_HEADER_BYTES = 16
_ALIGNMENT = 8


def _aligned(offset: int) -> int:
    return offset + (-offset % _ALIGNMENT)


def decode_window(raw: bytes) -> list[dict[str, Any]]:
    """The messages of one server window, with numpy arrays in place of the buffer placeholders."""
    inner_size = int.from_bytes(raw[0:8], "little")
    compressed_size = int.from_bytes(raw[8:16], "little")
    compressed = raw[_HEADER_BYTES:_HEADER_BYTES + compressed_size]
    payload = msgspec.msgpack.decode(zstandard.ZstdDecompressor().decompress(compressed, max_output_size=inner_size))
    buffers, offset = [], _HEADER_BYTES + compressed_size
    for length in payload.get("binaryBufferLengths", ()):
        offset = _aligned(offset)
        buffers.append(raw[offset:offset + length])
        offset += length

    def restore(value: Any) -> Any:
        if isinstance(value, dict):
            if "__binary_index" in value and "dtype" in value:
                return np.frombuffer(buffers[value["__binary_index"]], dtype=np.dtype(value["dtype"]))
            return {key: restore(item) for key, item in value.items()}
        if isinstance(value, list):
            return [restore(item) for item in value]
        return value

    return [restore(message) for message in payload["messages"]]


class HeadlessViserClient:
    """Connects to a viser server and mirrors its GUI and scene; ``close()`` when done.

    ``gui`` maps a GUI element's uuid to ``{"type", "props", "value", "container_uuid"}``;
    ``scene`` maps a scene node's name to ``{"type", "props", "position"}``. Read them under
    :meth:`wait_for`, which waits until a predicate over the client holds.
    """

    def __init__(self, url: str, *, timeout_s: float = 10.0, origin: str | None = None,
                 host: str | None = None) -> None:
        """``origin``: the handshake's ``Origin`` header (a browser's page; default none, as a
        script). ``host``: the name the page was opened as (a DNS-rebound name): the TCP
        connection still goes to ``url``'s address, the handshake's one ``Host`` header says ``host``."""
        ws_url = "ws" + url[len("http"):] if url.startswith("http") else url
        parsed = urllib.parse.urlsplit(ws_url)
        sock = None
        if host is not None:
            sock = socket.create_connection((parsed.hostname, parsed.port), timeout=timeout_s)
            ws_url = parsed._replace(netloc=f"{host}:{parsed.port}").geturl()
        self._socket = websockets.sync.client.connect(
            ws_url, sock=sock, origin=origin, subprotocols=[f"viser-v{viser.__version__}"], max_size=None,
            compression=None, open_timeout=timeout_s)
        self.gui: dict[str, dict[str, Any]] = {}
        self.scene: dict[str, dict[str, Any]] = {}
        self.notifications: list[dict[str, Any]] = []
        self.replay_done = False
        self.closed_reason: str | None = None
        self._changed = threading.Condition()
        self._reader = threading.Thread(target=self._read, name="headless-viser-client", daemon=True)
        self._reader.start()
        self._send(type="ViewerCameraMessage", wxyz=(1.0, 0.0, 0.0, 0.0), position=(0.0, -8.0, 6.0),
                   fov=1.0, near=0.01, far=1000.0, image_height=720, image_width=1280,
                   look_at=(0.0, 0.0, 0.0), up_direction=(0.0, 0.0, 1.0))

    # --- what a browser user does -------------------------------------------------------

    def set_value(self, uuid: str, value: Any) -> None:
        """Edit an input (number, slider, dropdown), as the browser sends it."""
        with self._changed:
            self.gui[uuid]["value"] = value
        self._send(type="GuiUpdateMessage", uuid=uuid, updates={"value": value})

    def click(self, uuid: str) -> None:
        """Press a button (the browser sends ``value: true``)."""
        self._send(type="GuiUpdateMessage", uuid=uuid, updates={"value": True})

    # --- reading the mirrored state ------------------------------------------------------

    def wait_for(self, predicate: Callable[[HeadlessViserClient], Any], timeout_s: float = 20.0, what: str = "") -> Any:
        """Wait until ``predicate(self)`` is truthy and return its value; TimeoutError naming ``what`` otherwise."""
        with self._changed:
            result = self._changed.wait_for(lambda: predicate(self) or self.closed_reason is not None, timeout_s)
            if result and self.closed_reason is None:
                return predicate(self)
            labels = sorted(str(element["props"].get("label")) for element in self.gui.values())
            raise TimeoutError(f"viser client: no {what or 'match'} within {timeout_s} s "
                               f"(closed: {self.closed_reason}; GUI labels: {labels})")

    def find(self, label: str, message_type: str | None = None) -> str | None:
        """The uuid of the GUI element labelled ``label`` (and of ``message_type``, e.g. ``GuiButtonMessage``)."""
        for uuid, element in self.gui.items():
            if element["props"].get("label") == label and (message_type is None or element["type"] == message_type):
                return uuid
        return None

    def elements(self, message_type: str) -> list[dict[str, Any]]:
        return [element for element in self.gui.values() if element["type"] == message_type]

    def close(self) -> None:
        self._socket.close()
        self._reader.join(timeout=5.0)

    # --- wire ---------------------------------------------------------------------------

    def _send(self, **message: Any) -> None:
        self._socket.send(msgspec.msgpack.encode(message))

    def _read(self) -> None:
        try:
            for raw in self._socket:
                messages = decode_window(raw)
                with self._changed:
                    for message in messages:
                        self._apply(message)
                    self._changed.notify_all()
        except websockets.exceptions.ConnectionClosed as closed:
            reason = str(closed)
        else:
            reason = "closed"
        with self._changed:
            self.closed_reason = reason
            self._changed.notify_all()

    def _apply(self, message: dict[str, Any]) -> None:
        kind = message.get("type", "")
        if kind == "ReplayDoneMessage":
            self.replay_done = True
        elif kind == "ResetGuiMessage":
            self.gui.clear()
        elif kind == "GuiUpdateMessage":
            element = self.gui.get(message["uuid"])
            if element is not None:
                for key, value in message["updates"].items():
                    if key == "value":
                        element["value"] = value
                    else:
                        element["props"][key] = value
        elif kind == "GuiRemoveMessage":
            self.gui.pop(message["uuid"], None)
        elif kind.startswith("Gui") and "uuid" in message and "props" in message:
            self.gui[message["uuid"]] = {"type": kind, "props": dict(message["props"]),
                                         "value": message.get("value"),
                                         "container_uuid": message.get("container_uuid")}
        elif kind == "NotificationMessage":
            self.notifications.append(message)
        elif kind == "SceneNodeUpdateMessage":
            node = self.scene.get(message["name"])
            if node is not None:
                node["props"].update(message["updates"])
        elif kind == "SetPositionMessage":
            node = self.scene.get(message["name"])
            if node is not None:
                node["position"] = tuple(message["position"])
        elif kind == "RemoveSceneNodeMessage":
            self.scene.pop(message["name"], None)
        elif "name" in message and "props" in message:  # a scene node's creation (BoxMessage, LineSegmentsMessage, ...)
            self.scene[message["name"]] = {"type": kind, "props": dict(message["props"]), "position": None}
