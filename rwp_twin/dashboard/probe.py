"""A scripted viser client that counts what the dashboard publishes, as a browser would see it.

It speaks viser 1.1.1's wire format: the ``viser-v<version>`` websocket
subprotocol; server frames are [8-byte inflated size][8-byte compressed
size][zstd msgpack][padding][raw arrays]; client messages are plain msgpack.
It sends one camera message so that the server treats it as a connected
viewer (GUI callbacks run for its edits). Used by the update-rate test and by
``rwp-twin bench dashboard``.
"""

from __future__ import annotations

import contextlib
import threading
import time
from collections import Counter
from dataclasses import dataclass, field
from typing import Any

import msgspec
import viser
import zstandard
from websockets.exceptions import ConnectionClosed
from websockets.sync.client import connect

SCENE_PREFIX = "/twin/"
"""A frame that moves any node under this (pendulum, wheel, ghost) is one scene update.

viser sends a pose only when it changed, so a pendulum at rest exactly
upright with a still wheel produces no scene updates at all."""


@dataclass
class ProbeCounts:
    """What arrived, by kind, and when the first and last frame did."""

    scene_updates: int = 0
    """Websocket frames that moved the twin."""
    plot_updates: Counter = field(default_factory=Counter)
    """uPlot data updates per chart title."""
    frames: int = 0
    """Websocket frames (batches) received."""
    bytes: int = 0
    """Bytes received."""


def _decode_frame(raw: bytes) -> list[dict[str, Any]]:
    inflated_size = int.from_bytes(raw[0:8], "little")
    compressed_size = int.from_bytes(raw[8:16], "little")
    packed = zstandard.ZstdDecompressor().decompress(
        raw[16 : 16 + compressed_size], max_output_size=inflated_size
    )
    return msgspec.msgpack.decode(packed)["messages"]


def _camera_message() -> bytes:
    return msgspec.msgpack.encode({
        "type": "ViewerCameraMessage",
        "wxyz": (1.0, 0.0, 0.0, 0.0), "position": (0.5, 1.5, 0.6), "fov": 1.3,
        "near": 0.01, "far": 100.0, "image_height": 720, "image_width": 1280,
        "look_at": (0.0, 0.0, 0.3), "up_direction": (0.0, 0.0, 1.0),
    })


class Probe:
    """Connects in a background thread and counts; :meth:`rates` gives per-second figures."""

    def __init__(self, url: str) -> None:
        self._url = url
        self._lock = threading.Lock()
        self._counts = ProbeCounts()
        self._uplot_titles: dict[str, str] = {}
        self.gui_values: dict[str, Any] = {}
        """Last value per GUI input label the server sent (initial and updates)."""
        self._uuid_labels: dict[str, str] = {}
        self._socket: Any = None
        self._started = threading.Event()
        self._thread = threading.Thread(target=self._run, name="viser-probe", daemon=True)

    def __enter__(self) -> Probe:
        self._thread.start()
        if not self._started.wait(10.0):
            raise TimeoutError(f"could not connect to {self._url}")
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        """Disconnect and stop the thread."""
        if self._socket is not None:
            with contextlib.suppress(Exception):
                self._socket.close()
        self._thread.join(5.0)

    def _run(self) -> None:
        with connect(self._url, subprotocols=[f"viser-v{viser.__version__}"],
                     max_size=None, open_timeout=10) as socket:
            self._socket = socket
            socket.send(_camera_message())
            self._started.set()
            try:
                for raw in socket:
                    self._count(raw)
            except ConnectionClosed:
                return

    def _count(self, raw: bytes) -> None:
        messages = _decode_frame(raw)
        with self._lock:
            self._counts.frames += 1
            self._counts.bytes += len(raw)
            moved = False
            for message in messages:
                moved |= self._note(message)
            self._counts.scene_updates += moved

    def _note(self, message: dict[str, Any]) -> bool:
        """Record one message; True if it moved the twin."""
        kind = message.get("type")
        if kind == "SetOrientationMessage":
            return str(message.get("name", "")).startswith(SCENE_PREFIX)
        if kind == "GuiUplotMessage":
            self._uplot_titles[message["uuid"]] = message["props"].get("title") or ""
        elif kind == "GuiUpdateMessage":
            uuid, updates = message["uuid"], message["updates"]
            if uuid in self._uplot_titles and "data" in updates:
                self._counts.plot_updates[self._uplot_titles[uuid]] += 1
            elif uuid in self._uuid_labels and "value" in updates:
                self.gui_values[self._uuid_labels[uuid]] = updates["value"]
        elif "props" in message and "value" in message and "uuid" in message:
            label = message["props"].get("label")
            if label:
                self._uuid_labels[message["uuid"]] = label
                self.gui_values[label] = message["value"]
        return False

    def uuid_of(self, label: str) -> str:
        """The uuid of the GUI input labelled ``label`` (as this client saw it created)."""
        with self._lock:
            for uuid, name in self._uuid_labels.items():
                if name == label:
                    return uuid
        raise KeyError(label)

    def set_value(self, label: str, value: Any) -> None:
        """Send a GUI edit as a browser does when the user changes an input."""
        message = {"type": "GuiUpdateMessage", "uuid": self.uuid_of(label),
                   "updates": {"value": value}}
        with self._lock:
            self.gui_values[label] = value  # what this "browser" now shows
        self._socket.send(msgspec.msgpack.encode(message))

    def snapshot(self) -> ProbeCounts:
        """A copy of the counts so far."""
        with self._lock:
            c = self._counts
            return ProbeCounts(c.scene_updates, Counter(c.plot_updates), c.frames, c.bytes)

    def rates(self, seconds: float) -> dict[str, float]:
        """Scene and per-chart plot updates per second over the next ``seconds``."""
        before = self.snapshot()
        start = time.perf_counter()
        time.sleep(seconds)
        after = self.snapshot()
        elapsed = time.perf_counter() - start
        rates = {"scene": (after.scene_updates - before.scene_updates) / elapsed,
                 "frames": (after.frames - before.frames) / elapsed,
                 "bytes": (after.bytes - before.bytes) / elapsed}
        for title, count in after.plot_updates.items():
            rates[f"plot: {title}"] = (count - before.plot_updates.get(title, 0)) / elapsed
        return rates
