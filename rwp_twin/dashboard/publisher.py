"""The publishing thread: reads telemetry at 30 Hz and updates the scene and the plots.

It runs in the dashboard process, never in the loop: each frame it takes one
telemetry window from its :class:`Feed` (the live loop or a replay), poses
the twin, pushes the plots and, a few times a second, the status text. It
keeps an absolute schedule (frame k at t0 + k/rate) so a slow frame does not
shift the next ones, and it skips frames it is too late for rather than
queueing them. Its own CPU time is measured so that the publishing cost can
be reported (``rwp-twin bench dashboard``).

With a :class:`~rwp_twin.dashboard.pace.Pace` it publishes the scene and the charts
only every :meth:`~rwp_twin.dashboard.pace.Pace.divider`-th frame, so that a page that
cannot keep up (software WebGL) is not buried under a backlog that would delay the
banner; the status (the banner, the badge) keeps its five updates a second.
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol

import viser

from rwp_twin.control.layout import MODE_NAMES
from rwp_twin.dashboard.link import LoopStatus
from rwp_twin.dashboard.pace import Pace
from rwp_twin.dashboard.plots import WINDOW_SECONDS, LivePlots
from rwp_twin.dashboard.scene import TwinGeometry, TwinScene
from rwp_twin.dashboard.telemetry import TelemetryWindow

FRAME_RATE = 30.0
"""Scene and plot updates per second."""
STATUS_EVERY = 6
"""Frames between status refreshes (5 per second at 30 Hz)."""


class Feed(Protocol):
    """Where frames come from: a live loop link or a replay."""

    def window(self, seconds: float) -> TelemetryWindow | None:
        """The newest ``seconds`` of telemetry (None: nothing yet)."""

    def status(self) -> LoopStatus:
        """Connection and supervisor state to show."""

    def changed_elsewhere(self) -> bool:
        """Whether the settings shown are stale (another client changed the loop)."""


@dataclass
class PublisherStats:
    """Counters since the publisher started."""

    frames: int = 0
    """Frames published."""
    skipped: int = 0
    """Frames dropped because the previous one ran past their time."""
    empty: int = 0
    """Frames with no telemetry to show."""
    cpu: float = 0.0
    """CPU time of the publishing thread [s]."""
    wall: float = 0.0
    """Wall time since the start [s]."""

    @property
    def cpu_fraction(self) -> float:
        """CPU time over wall time of the publishing thread (1.0 = one core)."""
        return self.cpu / self.wall if self.wall > 0 else math.nan


def pose_of(window: TelemetryWindow) -> tuple[float, float, float | None]:
    """(θ drawn, θ_r drawn, θ̂ for the ghost) [rad] from the newest sample.

    The solid pendulum is the true state when the plant is simulated and the
    encoder reading on the rig; the ghost is the estimate (None while undefined).
    """
    theta = window.last("theta") if window.theta is not None else window.last("theta_measured")
    wheel = (window.last("wheel_angle") if window.wheel_angle is not None
             else window.last("wheel_angle_measured"))
    estimate = window.last("theta_hat")
    return theta, wheel, estimate if math.isfinite(estimate) else None


def mode_of(window: TelemetryWindow) -> str | None:
    """The controller's mode at the newest sample by name (None: the window has no mode)."""
    if window.controller_mode is None:
        return None
    code = window.last("controller_mode")
    return MODE_NAMES[int(code)] if 0 <= code < len(MODE_NAMES) else None


class Publisher:
    """Publishes ``feed()`` into ``scene`` and ``plots`` from a daemon thread."""

    def __init__(
        self,
        server: viser.ViserServer,
        scene: TwinScene,
        plots: LivePlots,
        feed: Callable[[], Feed],
        *,
        geometry: Callable[[], TwinGeometry],
        wheel_speed_per_bias: Callable[[], float],
        on_status: Callable[[LoopStatus], None],
        on_resync: Callable[[], None] = lambda: None,
        on_window: Callable[[TelemetryWindow], None] = lambda _window: None,
        rate: float = FRAME_RATE,
        pace: Callable[[float], Pace] | None = None,
    ) -> None:
        self._server = server
        self._scene, self._plots = scene, plots
        self._feed, self._geometry = feed, geometry
        self._ratio, self._on_status, self._on_resync = wheel_speed_per_bias, on_status, on_resync
        self._on_window = on_window
        """Called with each frame's window after the plots (the model-fit monitor)."""
        self._period = 1.0 / rate
        self.pace = pace(rate) if pace is not None else None
        """The scene and charts' rate, kept to the slowest page's (None: every frame)."""
        self._next_data = 0
        """The first frame index at which the scene and charts are published again."""
        self._stop = threading.Event()
        self.stats = PublisherStats()
        self.errors: list[str] = []
        """Messages of exceptions a frame raised (the thread carries on)."""
        self._thread = threading.Thread(target=self._run, name="dashboard-publisher", daemon=True)

    def start(self) -> None:
        """Start the thread."""
        self._thread.start()

    def stop(self) -> None:
        """Stop the thread and wait for it."""
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(5.0)

    def frame(self, index: int) -> None:
        """Publish one frame (called by the thread; tests call it directly)."""
        feed = self._feed()
        if index % STATUS_EVERY == 0:  # first: a feed that fails below must still be shown
            with self._server.atomic():
                self._publish_status(feed)
        if self.pace is not None:
            if index < self._next_data:
                return
            self._next_data = index + self.pace.divider()
        window = feed.window(WINDOW_SECONDS)
        with self._server.atomic():
            self._scene.set_geometry(self._geometry())
            if window is None or len(window) == 0:
                self.stats.empty += 1
                return
            self._scene.show_pose(*pose_of(window))
            self._scene.show_mode(mode_of(window))
            self._plots.update(window, self._ratio())
            self._on_window(window)

    def _publish_status(self, feed: Feed) -> None:
        """The feed's status to the scene and the panels; a feed that raises (a closed or
        vanished loop) is shown as unreachable, with the reason, rather than not at all."""
        try:
            status = feed.status()
            resync = feed.changed_elsewhere()
        except Exception as exc:
            status = LoopStatus(connected=False, backend=getattr(feed, "backend", "sim"),
                                state="unreachable", mode="unknown",
                                detail=f"{type(exc).__name__}: {exc}")
            resync = False
        self._scene.show_status(status.armed, status.fault)
        self._on_status(status)
        if resync:
            self._on_resync()

    def _run(self) -> None:
        start, cpu0 = time.perf_counter(), time.thread_time()
        index = 0
        while not self._stop.is_set():
            try:
                if self.pace is not None:
                    self.pace.update()
                self.frame(index)
            except Exception as exc:  # a frame's failure must not end the dashboard
                self.errors.append(f"{type(exc).__name__}: {exc}")
                del self.errors[:-20]
            self.stats.frames += 1
            index += 1
            now = time.perf_counter()
            due = start + index * self._period
            if now > due:  # late: skip to the next slot instead of bunching frames up
                missed = math.floor((now - due) / self._period) + 1
                self.stats.skipped += missed
                index += missed
                due = start + index * self._period
            self.stats.cpu = time.thread_time() - cpu0
            self.stats.wall = now - start
            self._stop.wait(max(due - time.perf_counter(), 0.0))
