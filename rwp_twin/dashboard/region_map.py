"""The catching region as a live map in the dashboard, with the estimate as a moving dot.

A folder with one image: the cells of (θ0, θ̇0) the loop in force catches
(:func:`rwp_twin.region.map.catching_map`: this loop's parameters with the flywheel in
force, its K, clamp, cut-off, rate, sensors and estimator with its options), the
semi-analytic slab's edges in red, and the current estimate (θ̂, θ̇̂) as a dot, so a
kick that throws the state out of the region shows before the pendulum falls.

Its own thread drives it: every :data:`POLL` seconds it compares the
configuration in force with the one drawn, and on a change has a worker process
(:mod:`rwp_twin.dashboard.worker`) compute a :data:`DRAFT` × DRAFT map first,
then a :data:`FINE` × FINE one (killed if the configuration moves again); in
between it redraws the dot from the newest telemetry. Nothing heavy runs in the
serve process, beside its E-STOP, nor on the loop's tick (another process).

With *probability on identified rigs* ticked and an Identify fit made, each cell shows
instead the fraction of :data:`PLANTS` rigs drawn from the fit's covariance
(:func:`rwp_twin.identify.uncertainty.draw_plants`) on which the loop in force catches
it (:func:`rwp_twin.region.map.catching_probability`), shaded from grey (never) to green
(always), on a :data:`DRAFT` then :data:`PROBABILITY_FINE` grid.

The map is drawn for the wheel at its steady speed ω* (−δ·k1/k3 with an estimator
that does not estimate the bias δ, else 0). When the steady state leaves the region
(ω* beyond the supervisor's wheel-speed limit, or upright at rest not caught) the
folder says so in bold and every browser gets a notification; the value stays applied.
"""

from __future__ import annotations

import dataclasses
import math
import threading
import time
from collections.abc import Callable
from typing import Any

import numpy as np
import viser

from rwp_twin.dashboard.angles import wrapped
from rwp_twin.dashboard.worker import GIB, Budget, CancelledError, Worker
from rwp_twin.errors import UserError
from rwp_twin.estimators.layout import BIAS_KINDS
from rwp_twin.params import Params
from rwp_twin.region.map import RegionMap, catching_map

DRAFT = 16
"""Cells per side of the first map after a change."""
FINE = 40
"""Cells per side of the map that follows it."""
PIXELS = 240
"""Side of the image [px]."""
POLL = 0.2
"""Seconds between two looks at the configuration and the telemetry (a browser decodes each
new picture: a few a second are enough for a dot and light on a page without a GPU)."""
HORIZON = 3.0
"""Simulated time per cell [s] (over the 1 s settling window; caught cells decide by ~1 s)."""
CAUGHT = np.array([70, 170, 95], dtype=np.uint8)
LOST = np.array([226, 226, 226], dtype=np.uint8)
SLAB = np.array([210, 30, 30], dtype=np.uint8)
AXES = np.array([120, 120, 120], dtype=np.uint8)
DOT = np.array([25, 80, 220], dtype=np.uint8)
PLANTS = 32
"""Rigs drawn per cell for the probability map (as ``region --uncertainty``'s default)."""
PROBABILITY_FINE = 24
"""Cells per side of the probability map after its draft: 33 maps of 24 × 24 take about
the time of three 40 × 40 ones."""
MAP_BUDGET = Budget(seconds=600.0, memory=3 * GIB)
"""What one map may use: the 40 × 40 map takes about 0.3 s, but a worker's first map on a
cold numba cache compiles the batch (48–100 s measured on a loaded 2-core machine)."""
Notify = Callable[[str, str], None]
"""Tell every browser (title, body)."""


@dataclasses.dataclass(frozen=True)
class MapRequest:
    """Everything the map depends on; a new one means a new map."""

    params: Params
    controller: Any
    estimator: Any
    rate: float
    wheel_speed: float
    theta_span: float
    rate_span: float
    wheel_speed_limit: float
    drawn_from: Params | None = None
    """Parameters with an [uncertainty] table to draw :data:`PLANTS` rigs from (the
    identified twin's), or None for the plain map."""

    def grids(self) -> tuple[int, int]:
        """Cells per side of the draft and of the map after it."""
        return (DRAFT, FINE) if self.drawn_from is None else (DRAFT, PROBABILITY_FINE)

    def compute(self, cells: int) -> RegionMap:
        """The map on a cells × cells grid (with the probability when ``drawn_from``)."""
        theta = np.linspace(-self.theta_span, self.theta_span, cells)
        theta_dot = np.linspace(-self.rate_span, self.rate_span, cells)
        if self.drawn_from is None:
            return catching_map(self.params, theta, theta_dot, wheel_speed=self.wheel_speed,
                                estimator=self.estimator, rate=self.rate, horizon=HORIZON,
                                controller=self.controller)
        from rwp_twin.identify.uncertainty import draw_plants
        from rwp_twin.region.map import catching_probability

        plants, _ = draw_plants(self.drawn_from, PLANTS)
        plants = [dataclasses.replace(p, sensors=self.params.sensors) for p in plants]
        return catching_probability(self.params, plants, theta, theta_dot,
                                    wheel_speed=self.wheel_speed, estimator=self.estimator,
                                    rate=self.rate, horizon=HORIZON, controller=self.controller)


def request_of(session: Any, drawn_from: Params | None = None) -> MapRequest:
    """The map request of the configuration a :class:`~rwp_twin.dashboard.session.Session`
    has in force (the sensors are the tunables', the model the flywheel in force)."""
    prepared, link = session.prepared, session.link
    tun, controller = prepared.tunables, prepared.controller
    sensors = dataclasses.replace(
        prepared.params.sensors, pendulum_bias=float(tun.sensor_bias),
        noise_std=float(tun.noise_std), pendulum_cpr=int(tun.pendulum_cpr),
        wheel_cpr=int(tun.wheel_cpr))
    params = dataclasses.replace(prepared.params, sensors=sensors)
    k1, _, k3 = controller.K
    biased = prepared.estimator.kind not in BIAS_KINDS
    wheel = -float(tun.sensor_bias) * k1 / k3 if biased and k3 != 0 else 0.0
    from rwp_twin.control.catching_bound import current_catching_bound

    bound = current_catching_bound(params, controller.max_current)
    span = max(0.5, 2.0 * bound.reach / abs(bound.row[1])) if bound.row[1] else 2.0
    return MapRequest(params, controller, prepared.estimator, 1.0 / link.dt, wheel,
                      controller.tilt_limit, float(span), float(link.limits.wheel_speed_limit),
                      drawn_from)


def render(result: RegionMap, pixels: int = PIXELS) -> np.ndarray:
    """The map as an RGB image, θ0 to the right, θ̇0 upwards; the slab's edges and the axes."""
    n_rate, n_theta = result.caught.shape
    rows = (np.arange(pixels) * n_rate // pixels)[::-1]  # top row = largest θ̇0
    cols = np.arange(pixels) * n_theta // pixels
    if result.probability is None:
        image = np.where(result.caught[np.ix_(rows, cols)][..., None], CAUGHT,
                         LOST).astype(np.uint8)
    else:  # from LOST (never caught) to CAUGHT (caught on every rig drawn)
        p = result.probability[np.ix_(rows, cols)][..., None]
        image = np.round(LOST + p * (CAUGHT.astype(float) - LOST)).astype(np.uint8)
    x_of, y_of = _axes(result, pixels)
    image[:, int(np.clip(x_of(0.0), 0, pixels - 1))] = AXES
    image[int(np.clip(y_of(0.0), 0, pixels - 1)), :] = AXES
    rate = np.linspace(result.theta_dot[0], result.theta_dot[-1], 4 * pixels)
    for edge in result.bound.theta_limits(rate, result.wheel_speed):
        x, y = np.round(x_of(edge)).astype(int), np.round(y_of(rate)).astype(int)
        inside = (x >= 0) & (x < pixels) & (y >= 0) & (y < pixels)
        image[y[inside], x[inside]] = SLAB
    return image


def _axes(result: RegionMap, pixels: int) -> tuple[Callable[[Any], Any], Callable[[Any], Any]]:
    """Pixel coordinates (column of θ, row of θ̇) of the cell centres' extent."""
    t0, t1 = result.theta[0], result.theta[-1]
    r0, r1 = result.theta_dot[0], result.theta_dot[-1]
    half_t = (t1 - t0) / (len(result.theta) - 1) / 2
    half_r = (r1 - r0) / (len(result.theta_dot) - 1) / 2

    def x_of(theta: Any) -> Any:
        return (np.asarray(theta) - (t0 - half_t)) / (t1 - t0 + 2 * half_t) * pixels - 0.5

    def y_of(rate: Any) -> Any:
        return ((r1 + half_r) - np.asarray(rate)) / (r1 - r0 + 2 * half_r) * pixels - 0.5

    return x_of, y_of


def with_dot(base: np.ndarray, result: RegionMap, theta: float, theta_dot: float) -> np.ndarray:
    """``base`` with the estimate (θ̂, θ̇̂) as a dot, held at the border when outside."""
    image = base.copy()
    if not (math.isfinite(theta) and math.isfinite(theta_dot)):
        return image
    pixels = image.shape[0]
    x_of, y_of = _axes(result, pixels)
    x = float(np.clip(x_of(theta), 0, pixels - 1))
    y = float(np.clip(y_of(theta_dot), 0, pixels - 1))
    yy, xx = np.ogrid[:pixels, :pixels]
    distance = (xx - x) ** 2 + (yy - y) ** 2
    image[distance <= 36] = 255
    image[distance <= 16] = DOT
    return image


def steady_state_warning(request: MapRequest, result: RegionMap) -> str:
    """Why the configuration's own steady state is outside the region ('' if it is not)."""
    if abs(request.wheel_speed) > request.wheel_speed_limit:
        return (f"the bias drives the wheel to −δ·k1/k3 = {request.wheel_speed:.3g} rad/s, "
                f"beyond the supervisor's {request.wheel_speed_limit:g} rad/s: the steady "
                "state leaves the region and the loop will trip")
    i = int(np.argmin(np.abs(result.theta_dot)))
    j = int(np.argmin(np.abs(result.theta)))
    if not result.caught[i, j]:
        return ("upright at rest is outside the catching region of this configuration: the "
                "loop will not hold it")
    return ""


class RegionMapPanel:
    """The folder and its worker thread; :meth:`stop` ends the thread."""

    def __init__(self, gui: viser.GuiApi, session: Any, estimate: Callable[[], tuple[float, float]],
                 notify: Notify | None = None,
                 identified: Callable[[], Params | None] | None = None) -> None:
        self._session = session
        self._estimate = estimate
        self._notify = notify
        self._identified = identified or (lambda: None)
        with gui.add_folder("Catching region", expand_by_default=True):
            self.image = gui.add_image(np.full((PIXELS, PIXELS, 3), 240, dtype=np.uint8),
                                       format="png")  # sharp cell edges and a small file
            self.text = gui.add_markdown("computing the catching region…")
            self.probability = gui.add_checkbox(
                "probability on identified rigs", initial_value=False,
                hint=f"shade each cell by the fraction of {PLANTS} rigs drawn from the "
                     "Identify fit's covariance that the loop in force catches")
        self.result: RegionMap | None = None
        self.warning = ""
        self.maps_drawn = 0
        """Maps drawn so far (the browser test waits on it)."""
        self._base: np.ndarray | None = None
        self._dot: tuple[int, int] | None = None
        self._drawn: MapRequest | None = None
        self._stop = threading.Event()
        self.worker = Worker("catching region", MAP_BUDGET)
        """The process the maps are computed in."""
        self._thread = threading.Thread(target=self._run, name="region-map", daemon=True)
        self._thread.start()

    def stop(self) -> None:
        """End the thread and kill the map in progress."""
        self._stop.set()
        self.worker.close()
        if threading.current_thread() is not self._thread:
            self._thread.join(timeout=5.0)

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                self._step()
            except CancelledError:
                pass  # stopping, or the configuration moved: the next step starts over
            except Exception as exc:  # a map must never take the dashboard down
                self.text.content = f"catching region unavailable: {exc}"
                self._drawn = None
                self._stop.wait(1.0)
            self._stop.wait(POLL)

    def _request(self) -> MapRequest:
        """The map wanted now: the plain one, or the probability on the identified rigs."""
        drawn_from = self._identified() if self.probability.value else None
        return request_of(self._session, drawn_from)

    def _step(self) -> None:
        request = self._request()
        if request != self._drawn:
            for cells in request.grids():
                start = time.perf_counter()
                result = self.worker.run(request.compute, cells,
                                         keep_going=lambda: self._still_wanted(request))
                elapsed = time.perf_counter() - start
                if self._stop.is_set():
                    return
                self._show(request, result, elapsed)
                if self._request() != request:
                    return  # changed meanwhile: start over at the draft
            self._drawn = request
        self._move_dot()

    def _still_wanted(self, request: MapRequest) -> bool:
        """Whether the map of ``request`` is still the one to draw."""
        if self._stop.is_set():
            return False
        try:
            return self._request() == request
        except (UserError, ValueError):
            return True  # a session between two states: let the map finish

    def _show(self, request: MapRequest, result: RegionMap, elapsed: float) -> None:
        self.result, self._base = result, render(result)
        self._dot = None
        self._move_dot()
        self.maps_drawn += 1
        warning = steady_state_warning(request, result)
        n = result.caught.shape[0]
        text = (f"θ0 ±{request.theta_span:.3g} rad →, θ̇0 ±{request.rate_span:.3g} rad/s ↑, "
                f"wheel at {request.wheel_speed:.3g} rad/s: {int(result.caught.sum())} of "
                f"{result.caught.size} cells caught ({n}×{n}, {elapsed * 1e3:.0f} ms). Green: "
                "caught; red: catching slab; dot: the estimate (θ̂, θ̇̂).")
        if result.probability is not None:
            text = (f"θ0 ±{request.theta_span:.3g} rad →, θ̇0 ±{request.rate_span:.3g} rad/s ↑: "
                    f"probability of catching on {result.plants} rigs drawn from the Identify "
                    f"fit's covariance, mean {float(result.probability.mean()):.2f}, certain in "
                    f"{int((result.probability == 1).sum())} of {result.caught.size} cells "
                    f"({n}×{n}, {elapsed:.1f} s). Grey: never; green: always; dot: the "
                    "estimate.")
        elif self.probability.value:
            text += "  \n(probability: make an Identify fit first.)"
        if warning:
            text += f"  \n**Warning: {warning}.**"
        self.text.content = text
        if warning and warning != self.warning and self._notify is not None:
            self._notify("Steady state outside the catching region", warning)
        self.warning = warning

    def _move_dot(self) -> None:
        if self._base is None or self.result is None:
            return
        theta, rate = self._estimate()
        theta = wrapped(theta)  # the loop's θ counts turns; the map's axis is one turn
        x_of, y_of = _axes(self.result, PIXELS)
        finite = math.isfinite(theta) and math.isfinite(rate)
        # A new picture only when the dot moved by a pixel: the estimate dithers by less.
        where = (round(float(np.clip(x_of(theta), -1, PIXELS))),
                 round(float(np.clip(y_of(rate), -1, PIXELS)))) if finite else (-2, -2)
        if where == self._dot:
            return
        self._dot = where
        self.image.image = with_dot(self._base, self.result, theta, rate)
