"""The dashboard: one viser server showing one loop (or a replay) to every browser.

:class:`Dashboard` lays out the 3D twin in the middle, the control folders
docked on the right and the live plots docked on the left, and runs the
publishing thread. All browsers share the server's GUI and scene, so a change
from one shows in all. The dashboard holds a :class:`LoopLink` but never runs
a loop: stopping it leaves the loop (and the rig) as they were.
"""

from __future__ import annotations

import contextlib
import dataclasses
import io
import math
import socket
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path

import viser

from rwp_twin import checks
from rwp_twin.dashboard.access import WILDCARD_HOSTS, DashboardAccess, guard, new_token
from rwp_twin.dashboard.carry import carry_over
from rwp_twin.dashboard.fit_monitor import FitMonitor, FitMonitorPlot
from rwp_twin.dashboard.health import HealthView
from rwp_twin.dashboard.identify_panel import IdentifyPanel, IdentifyState, UseParams
from rwp_twin.dashboard.launch import (
    DASHBOARD_ESTIMATOR,
    LoopRequest,
    connect,
    loop_spec,
    start,
    stop_owned,
)
from rwp_twin.dashboard.limit_cycle import analyse
from rwp_twin.dashboard.link import LoopLink, LoopStatus
from rwp_twin.dashboard.pace import Pace, PageLag
from rwp_twin.dashboard.panels import BACKEND_LABELS, BackendSwitch, Panels
from rwp_twin.dashboard.phone import PhoneChart
from rwp_twin.dashboard.plots import LivePlots
from rwp_twin.dashboard.publisher import Feed, Publisher
from rwp_twin.dashboard.record import RecordPanel
from rwp_twin.dashboard.region_map import RegionMapPanel
from rwp_twin.dashboard.replay import Loader, ReplayPanel
from rwp_twin.dashboard.replay_estimator import ReplayEstimator
from rwp_twin.dashboard.rig_picker import RigPicker, SwitchRig
from rwp_twin.dashboard.scene import TwinGeometry, TwinScene, place_camera
from rwp_twin.dashboard.scope import ScopeControls, configuration_command
from rwp_twin.dashboard.session import Session
from rwp_twin.dashboard.telemetry import TelemetryWindow
from rwp_twin.dashboard.worker import CancelledError, ensure_fork_server
from rwp_twin.errors import UserError
from rwp_twin.identify.model import Lumped
from rwp_twin.identify.physical import lumped_of
from rwp_twin.params import Params, preset
from rwp_twin.runtime.recorder import load_recording
from rwp_twin.runtime.supervisor import SafetyLimits
from rwp_twin.runtime.tunables import Tunables

PLOTS_WIDTH = 460
"""Width of the docked plots panel [px]."""
REBUILT_WIDTH_AGAIN_S = (1.0, 3.0, 10.0)
"""When the plots panel's width is sent again after a rebuild [s after it]. viser 1.1.1's
client can leave a panel that replaces a docked one at its default ~300 px (seen after a
bias change, a kick and a rebuild: 280 px charts); the same width sent once the page
holds the new panel is applied. What is sent again is the width last chosen by
:meth:`Dashboard.set_plots_width`, never a stale one; a user's drag in the page (which
viser does not report to the server) in those 10 s is undone once."""
OPENING_TILT = 0.05
"""Tilt [rad] a simulated loop this dashboard started is reset to, and armed from, when the
first browser connects, so that the page opens on the controller catching the pendulum."""


def _no_switch(name: str) -> str:
    raise UserError(f"backend {name}: this dashboard attached to a running loop; stop that loop "
                    f"and start `rwp-twin serve --backend {name}` to switch")


class Dashboard:
    """See the module docstring. ``switch_backend`` replaces the loop (the app owns it)."""

    def __init__(
        self,
        link: LoopLink,
        *,
        host: str = "127.0.0.1",
        port: int = 8080,
        switch_backend: BackendSwitch | None = None,
        recordings: Callable[[], list[str]] | None = None,
        load_recording: Loader | None = None,
        token: str | None = None,
        switch_preset: BackendSwitch | None = None,
        opening_tilt: float | None = None,
        use_params: UseParams | None = None,
        loop_request: Callable[[], LoopRequest] | None = None,
        switch_rig: SwitchRig | None = None,
        record_folder: Path | None = None,
    ) -> None:
        with contextlib.redirect_stdout(io.StringIO()):  # viser prints a banner regardless
            self.server = viser.ViserServer(host=host, port=port, label="rwp-twin",
                                            verbose=False)
        self.access: DashboardAccess = guard(self.server, token or new_token(), host)
        """The secret every browser and websocket client must present (see access.py)."""
        self.server.gui.configure_theme(control_width="large", show_share_button=False,
                                        brand_color=(40, 110, 200))
        self._switch = switch_backend or _no_switch
        self._switch_preset = switch_preset
        self._opening_tilt = opening_tilt
        self.server.on_client_connect(lambda _client: self._open_with_a_catch())
        self.page_lag = PageLag(self.server.get_clients)
        """How far behind the slowest page is (the publisher keeps its pace to it)."""
        self.server.on_client_connect(lambda _client: self.page_lag.poll())
        self.server.on_client_disconnect(lambda client: self.page_lag.forget(client.client_id))
        self._recordings = recordings
        self._load_recording = load_recording
        self._lock = threading.RLock()
        self.publisher: Publisher | None = None
        self._use_params = use_params
        self._loop_request = loop_request
        self._switch_rig = switch_rig
        self._record_folder = record_folder if record_folder is not None else Path("recordings")
        """Where the *record* button makes its folders (``serve --recordings``)."""
        self.identify_state = IdentifyState()
        """What the Identify folder fitted and used (kept across the rebuild after a restart)."""
        self.alarm = ""
        """A standing failure the loop's status cannot show (a backend switch or restart that
        failed), in the banner of every page until a later switch succeeds ('' if none)."""
        self._layout_due = threading.Event()
        """Set to cancel the pending width re-sends of the last rebuild."""
        self._plots_width = float(PLOTS_WIDTH)
        """The plots panel's width last chosen on the server [px]: what a re-send sends."""
        self._build(link)

    # --- layout -----------------------------------------------------------------------------

    def _build(self, link: LoopLink) -> None:
        self.link = link
        self.session = Session(link)
        geometry = TwinGeometry.from_params(self.session.params)
        self.scene = TwinScene(self.server.scene, geometry, BACKEND_LABELS[link.backend])
        place_camera(self.server, geometry)
        gui = self.server.gui
        gui.main_panel.dock_right()
        self.health = HealthView(gui)  # first: the top of the panel, above every folder
        self.panels = Panels(gui, self.session, self._switch, self._switch_preset,
                             notify_all=self._notify_estop)
        with self.panels.folders["plant"]:  # under the backend dropdown
            self.rig_picker = RigPicker(gui, self._switch_rig, getattr(link, "rig_file", None),
                                        order=self.panels.inputs["backend"].order + 0.01)
        self.identify = IdentifyPanel(gui, self.session, self.identify_state, self._recordings,
                                      self._use_params)
        self.monitor = FitMonitor(self._monitor_model())
        self.region_map = RegionMapPanel(gui, self.session, self._estimate,
                                         notify=self._notify_warning,
                                         identified=self._identified_uncertainty)
        plots_panel = gui.add_panel()
        with plots_panel.add_tab("Live plots", viser.Icon.CHART_LINE):
            self.plots = LivePlots(gui)
            self.scope = ScopeControls(gui, self.plots, self._command_line)
            with gui.add_folder("Record", order=40.0):  # above the Scope folder and charts
                self.record = RecordPanel(gui, lambda: self.link, self._record_folder)
        with plots_panel.add_tab("Model fit", viser.Icon.CHART_DOTS):
            self.monitor_plot = FitMonitorPlot(gui, self.monitor)
        with plots_panel.add_tab("Replay", viser.Icon.PLAYER_PLAY):
            self.replay = ReplayPanel(gui, self.scene, self._recordings, self._load_recording)
            self.replay_estimator = ReplayEstimator(gui, lambda: self.session.params,
                                                    self._replayed_path)
        plots_panel.dock_left()
        self.plots_panel = plots_panel
        self.set_plots_width(self._plots_width)
        # Under the badge and E-STOP, above the Plant folder; shown on a phone only.
        self.phone = PhoneChart(gui, self.plots, order=self.panels.folders["plant"].order - 0.4)
        self.publisher = Publisher(
            self.server, self.scene, self.plots, self._feed,
            geometry=lambda: TwinGeometry.from_params(self.session.params),
            wheel_speed_per_bias=lambda: self.session.wheel_speed_per_bias,
            on_status=self._show_status,
            on_resync=self.panels.sync,
            on_window=self._monitor_window,
            pace=lambda rate: Pace(self.page_lag.seconds, rate),
        )
        self.publisher.start()

    def _identified_uncertainty(self) -> Params | None:
        """The Identify fit's parameters with its covariance table (None before a fit)."""
        found = self.identify_state.found
        return None if found is None else found.uncertain_params()

    def _monitor_model(self) -> Lumped:
        """The model the twin's controller and estimators use: the identified constants
        (friction included) when the twin runs them, else those of its parameters."""
        used, params = self.identify_state.used, self.session.params
        return used.lumped if used is not None and used.params == params else lumped_of(params)

    def _monitor_window(self, window: TelemetryWindow) -> None:
        """Feed the model-fit monitor from the live loop (a replay is not the twin's loop)."""
        if self.replay.active:
            return
        model = self._monitor_model()
        if model != self.monitor.lumped:  # e.g. a flywheel edit changed b2
            self.monitor.set_model(model)
        if self.monitor.update(window) or self.monitor.paused:
            self.monitor_plot.update(float(window.t[-1]))
        self.phone.update()

    def _command_line(self) -> tuple[str, str]:
        """The ``rwp-twin serve`` line of this loop and a note (Scope folder's *copy as
        command*)."""
        request = self._loop_request() if self._loop_request is not None else None
        line, written = configuration_command(
            self.link.backend, None if request is None else request.rig, self.session.params,
            request.name if request is not None
            else str(getattr(getattr(self.link, "client", None), "name", "default")),
            1.0 / self.link.dt, Path.cwd())
        note = "" if written is None else f"the parameters are no preset's: written to {written}"
        return line, note

    def _replayed_path(self) -> str | None:
        replay = self.replay.replay
        return None if replay is None else str(replay.recording.path)

    def _notify_estop(self, title: str, body: str) -> None:
        """A failed E-STOP, to every browser, until it is closed by hand."""
        for client in self.server.get_clients().values():
            client.add_notification(title=title, body=body, color="red",
                                    auto_close_seconds=None)

    def _notify_warning(self, title: str, body: str) -> None:
        for client in self.server.get_clients().values():
            client.add_notification(title=title, body=body, color="yellow",
                                    auto_close_seconds=10.0)

    def _estimate(self) -> tuple[float, float]:
        """(θ̂, θ̇̂) of the newest telemetry sample, NaN while there is none."""
        window = self._feed().window(0.1)
        if window is None or len(window) == 0:
            return math.nan, math.nan
        return window.last("theta_hat"), window.last("theta_dot_hat")

    def _open_with_a_catch(self) -> None:
        """Once, for the first browser: reset to the opening tilt and arm (simulation only)."""
        with self._lock:
            tilt, self._opening_tilt = self._opening_tilt, None
        if tilt is None or self.link.backend != "sim":
            return
        try:
            self.session.command("reset", tilt)
            self.session.command("arm")
        except UserError as exc:  # e.g. the tilt is beyond a tightened cut-off: say so, go on
            self.panels.guards["plant"].status.reject(f"opening catch from {tilt:g} rad: {exc}")

    def _feed(self) -> Feed:
        return self.replay if self.replay.active else self.link

    def _show_status(self, status: LoopStatus) -> None:
        if not self.replay.active:
            self.panels.show_status(status)
        else:  # the badge and banner are about the live loop, which a replay does not stop
            try:
                status = self.link.status()
            except Exception as exc:
                status = LoopStatus(connected=False, backend=self.link.backend,
                                    state="unreachable", detail=f"{type(exc).__name__}: {exc}")
        self.health.show(status, self.alarm, self.panels.inputs.get("button_arm"))

    def carry_into(self, link: LoopLink, tunables: Tunables) -> None:
        """Apply the edits carried over to a restarted loop, then check whether the twin
        settles or sits in a limit cycle (dashboard/limit_cycle.py), in a worker."""
        state = self.identify_state
        try:
            link.apply(tunables)
        except UserError as exc:
            state.carried = f"your edits could not be carried over ({exc})"
        with self._lock:
            self.panels.sync()
            self.identify.show()
        used = state.used
        if used is None or self.link.backend != "sim":
            return
        state.verdict = "checking whether the twin settles or sits in a limit cycle…"
        self.identify.show()
        with state.lock:
            state.cycle_generation += 1
            generation = state.cycle_generation
        state.cycle_worker.supersede()  # a check of the twin before this restart is stale
        args = (self.session.params, self.session.tunables, 1.0 / self.link.dt,
                used.plant_options())
        threading.Thread(target=self._judge_cycle, args=(generation, *args), daemon=True,
                         name="limit-cycle").start()

    def _judge_cycle(self, generation: int, *args: object) -> None:
        state = self.identify_state
        try:
            verdict = state.cycle_worker.run(analyse, *args)
            with state.lock:
                if generation != state.cycle_generation:
                    return  # a newer restart's check will say
                state.verdict = verdict.markdown()
        except CancelledError:
            return
        except Exception as exc:  # said in the folder, not lost with the thread
            state.verdict = f"the limit-cycle check failed: {_reason(exc)}"
        panel = state.panel
        if panel is not None:
            panel.show()

    def fail(self, message: str) -> None:
        """Show ``message`` in every page's banner until a later switch succeeds."""
        self.alarm = message
        self.panels.guards["plant"].status.reject(message)

    def attach(self, link: LoopLink) -> None:
        """Show another loop (after a backend switch): rebuild GUI and scene for it."""
        with self._lock:
            self.alarm = ""
            self.record.close()  # a recording is of one loop: it ends with it
            if self.publisher is not None:
                self.publisher.stop()
            self.region_map.stop()
            self.replay_estimator.close()
            self.server.gui.reset()
            self.server.scene.reset()
            self._build(link)
            self._send_width_again(self.plots_panel)

    def set_plots_width(self, width: float) -> None:
        """Make the docked plots panel ``width`` px wide in every page, now and in the width
        re-sends after a rebuild (which would otherwise put a stale width back).

        Raises UserError for a width that is not a finite number of pixels ≥ 1."""
        with checks.as_error(UserError):
            self._plots_width = checks.in_range("the plots panel's width", width, 1.0,
                                                math.inf, "px")
        self.plots_panel.set_width(self._plots_width)

    def _send_width_again(self, panel: viser.PanelHandle) -> None:
        """Send ``panel`` the width last chosen (:meth:`set_plots_width`) again at
        :data:`REBUILT_WIDTH_AGAIN_S` (see there why), until the next rebuild or :meth:`stop`
        cancels it."""
        self._layout_due.set()
        cancelled = self._layout_due = threading.Event()

        def run() -> None:
            start = time.monotonic()
            for due in REBUILT_WIDTH_AGAIN_S:
                if cancelled.wait(max(0.0, start + due - time.monotonic())):
                    return
                with contextlib.suppress(RuntimeError):  # removed meanwhile: nothing to do
                    panel.set_width(self._plots_width)

        threading.Thread(target=run, name="rwp-twin-panel-width", daemon=True).start()

    # --- lifetime ---------------------------------------------------------------------------

    @property
    def port(self) -> int:
        """The port actually bound (viser moves to the next free one if asked for a busy one)."""
        return self.server.get_port()

    @property
    def url(self) -> str:
        """The address a browser opens, token included."""
        return self.access.url

    @property
    def websocket_url(self) -> str:
        """The address a scripted websocket client connects to, token included."""
        return self.access.websocket_url

    def stop(self) -> None:
        """Stop publishing and serving, kill the worker processes; the loop is left running
        and untouched."""
        self._layout_due.set()
        self.page_lag.stop()
        self.identify_state.worker.close()
        self.record.close()
        self.replay_estimator.close()
        if self.publisher is not None:
            self.publisher.stop()
        self.region_map.stop()
        with contextlib.redirect_stdout(io.StringIO()):  # viser's "Server stopped" line
            self.server.stop()


# --- rwp-twin serve ---------------------------------------------------------------------------


def _notify_all(server: viser.ViserServer, title: str, body: str, color: str) -> None:
    for client in server.get_clients().values():
        client.add_notification(title=title, body=body, color=color, auto_close_seconds=10.0)


class BackendSwitcher:
    """Replaces the loop this dashboard started by one on another backend."""

    def __init__(self, request: LoopRequest) -> None:
        self.request = request
        self.dashboard: Dashboard | None = None
        self._record = request.record
        """The recording folder asked for; restarts record beside it (_fresh_record)."""

    def __call__(self, backend: str) -> str:
        dashboard = self.dashboard
        assert dashboard is not None
        old = dashboard.link
        if backend == old.backend:
            return f"already on the {BACKEND_LABELS[backend]}"
        if getattr(old, "process", None) is None:
            _no_switch(backend)
        loop_spec(self.request, backend)  # a missing rig file or backend fails here, first
        threading.Thread(target=self._switch, args=(dashboard, backend), daemon=True).start()
        return f"switching to the {BACKEND_LABELS[backend]}…"

    def switch_preset(self, name: str) -> str:
        """Restart the simulated loop this dashboard started on the preset ``name``."""
        dashboard = self.dashboard
        assert dashboard is not None
        old = dashboard.link
        if old.backend != "sim":
            raise UserError("parameters: the CAN rig's come from its rig file")
        if getattr(old, "process", None) is None:
            raise UserError(f"parameters {name}: this dashboard attached to a running loop; "
                            f"start `rwp-twin serve --preset {name}` to use them")
        self.request = dataclasses.replace(self.request, params=preset(name), plant_options={})
        threading.Thread(target=self._switch, args=(dashboard, "sim"), daemon=True).start()
        return f"restarting the simulated plant on the {name} preset…"

    def switch_params(self, params: Params, plant_options: dict[str, float], label: str) -> str:
        """Restart the simulated loop this dashboard started on ``params`` with the plant's
        ``plant_options`` (the Identify folder's *Use for the twin*)."""
        dashboard = self.dashboard
        assert dashboard is not None
        old = dashboard.link
        if old.backend != "sim":
            raise UserError("use for the twin: the CAN rig is the real thing; switch the "
                            "backend to the simulated plant first")
        if getattr(old, "process", None) is None:
            raise UserError("use for the twin: this dashboard attached to a running loop; "
                            "write the parameters (`rwp-twin identify --out`) and serve them")
        limits = SafetyLimits.for_params(params)
        carried = carry_over(
            dashboard.session.tunables,
            Tunables.defaults(old.params, estimator=DASHBOARD_ESTIMATOR),
            Tunables.defaults(params, estimator=DASHBOARD_ESTIMATOR), params,
            self.request.rate, limits.max_current, limits.tilt_limit)
        dashboard.identify_state.carried = carried.summary()
        self.request = dataclasses.replace(self.request, params=params,
                                           plant_options=dict(plant_options))
        threading.Thread(target=self._switch, args=(dashboard, "sim", carried.tunables),
                         daemon=True).start()
        kept = f"; {carried.summary()}" if carried.summary() else ""
        return (f"restarting the simulated plant on the parameters {label}: a1 = "
                f"{params.a1:.5g}, b1 = {params.b1:.5g}, b2 = {params.b2:.5g}{kept}…")

    def switch_rig(self, rig: str) -> str:
        """Restart the loop this dashboard started on the CAN backend with the rig file
        ``rig`` (a path or a shipped name), read and checked before the loop is touched."""
        dashboard = self.dashboard
        assert dashboard is not None
        if getattr(dashboard.link, "process", None) is None:
            raise UserError(f"rig {rig}: this dashboard attached to a running loop; stop it "
                            f"and start `rwp-twin serve --rig {rig}`")
        request = dataclasses.replace(self.request, rig=Path(rig))
        loop_spec(request, "can")  # a rig file that does not load fails here: loop untouched
        self.request = request
        threading.Thread(target=self._switch, args=(dashboard, "can"), daemon=True).start()
        return f"switching to the CAN rig {rig}…"

    def _switch(self, dashboard: Dashboard, backend: str,
                tunables: Tunables | None = None) -> None:
        """Stop the old loop (zero current), start the new one; fall back if it fails.

        Every failure reaches the page (the banner of every browser, until a later switch
        succeeds), never only this process's stderr: a thread's exception is seen by no one.
        """
        previous = dashboard.link.backend
        stop_owned(dashboard.link)  # type: ignore[arg-type]
        try:
            link = start(self._fresh_record(), backend)
        except Exception as exc:
            reason = _reason(exc)
            try:
                fallback = start(self._fresh_record(), previous)
            except Exception as again:
                dashboard.fail(f"Switching to the {BACKEND_LABELS[backend]} failed ({reason}), "
                               f"and restarting the {BACKEND_LABELS[previous]} failed too "
                               f"({_reason(again)}): no loop runs. Restart `rwp-twin serve`.")
                return
            dashboard.attach(fallback)
            dashboard.fail(f"Switching to the {BACKEND_LABELS[backend]} failed ({reason}); "
                           f"back on the {BACKEND_LABELS[previous]}.")
            _notify_all(dashboard.server, f"{BACKEND_LABELS[backend]} unavailable", reason,
                        "red")
            return
        dashboard.attach(link)
        if tunables is not None:  # the user's edits, carried over (dashboard/carry.py)
            dashboard.carry_into(link, tunables)

    def _fresh_record(self) -> LoopRequest:
        """The request with a recording folder no earlier loop wrote: ``DIR``, else ``DIR-2``,
        ``DIR-3`` … (the recorder refuses a folder that is not empty, and the loop this one
        replaces wrote ``DIR``)."""
        record = self._record
        if record is None:
            return self.request
        fresh, n = record, 2
        while _used(fresh):
            fresh, n = record.with_name(f"{record.name}-{n}"), n + 1
        self.request = dataclasses.replace(self.request, record=fresh)
        return self.request


def _used(folder: Path) -> bool:
    """Whether ``folder`` exists and is not an empty directory (the recorder refuses it)."""
    return folder.exists() and (not folder.is_dir() or any(folder.iterdir()))


def _reason(exc: BaseException) -> str:
    """One line on why a loop did not start."""
    return str(exc) if isinstance(exc, UserError) else f"{type(exc).__name__}: {exc}"


def is_loopback(host: str) -> bool:
    """Whether ``host`` only accepts connections from this machine."""
    return host in ("localhost", "::1") or host.startswith("127.")


def serve(request: LoopRequest, *, host: str = "127.0.0.1", port: int = 8080,
          keep_loop: bool = False, recordings: Path | None = None,
          ready: Callable[[Dashboard], None] | None = None,
          stop: threading.Event | None = None) -> int:
    """Run the dashboard until ``stop`` is set (SIGINT/SIGTERM set it under the CLI).

    On the way out the dashboard stops; a loop it started is stopped too unless
    ``keep_loop`` (a later ``serve`` then re-attaches to it). ``ready`` is called with the
    dashboard once it serves, before its address is printed.
    """
    ensure_fork_server()  # here, in the main thread: see its docstring
    link = connect(request)
    switcher = BackendSwitcher(request)
    try:
        owned_sim = link.backend == "sim" and getattr(link, "process", None) is not None
        dashboard = Dashboard(link, host=host, port=port, switch_backend=switcher,
                              recordings=lambda: list_recordings(recordings),
                              load_recording=load_recording,
                              switch_preset=switcher.switch_preset,
                              use_params=switcher.switch_params,
                              loop_request=lambda: switcher.request,
                              switch_rig=switcher.switch_rig,
                              record_folder=recordings,
                              opening_tilt=OPENING_TILT if owned_sim else None)
    except BaseException:
        if keep_loop:
            link.close()
        else:
            stop_owned(link)
        raise
    switcher.dashboard = dashboard
    try:
        # Ready before the address is printed: whoever reads it may signal at once, and a
        # SIGTERM must then set `stop` (serve's handler unwinds only until it is ready).
        if ready is not None:
            ready(dashboard)
        announce(dashboard, host, port)
        (stop or threading.Event()).wait()
    finally:
        dashboard.stop()
        final = dashboard.link
        if keep_loop:
            final.close()
        else:
            stop_owned(final)  # type: ignore[arg-type]
    return 0


def announce(dashboard: Dashboard, host: str, port: int) -> None:
    """Print the address, and the warnings a user must see.

    On every interface (``0.0.0.0``, ``::``) the address printed is the one another
    machine would use: this machine's name; the loopback address follows for this one.
    """
    bound = dashboard.port
    wildcard = host in WILDCARD_HOSTS
    machine = socket.getfqdn() or socket.gethostname()
    shown = dashboard.access.url_for(machine) if wildcard else dashboard.url
    print(f"rwp-twin dashboard: {shown}  "
          f"({BACKEND_LABELS[dashboard.link.backend]}; Ctrl-C to stop)", flush=True)
    if wildcard:
        print(f"rwp-twin dashboard: on this machine: {dashboard.url}", flush=True)
    if bound != port and port != 0:
        print(f"rwp-twin serve: warning: port {port} is busy, using {bound}", file=sys.stderr)
    if not is_loopback(host):
        rig = dashboard.link.backend == "can"
        what = ("a CAN rig is attached: anyone who can reach this address and learns the "
                "token can drive it (the token travels unencrypted)") if rig \
            else "the token travels unencrypted over the network"
        where = (f"on all interfaces ({host or '0.0.0.0'}) of {machine}" if wildcard
                 else f"on {host}")
        print(f"rwp-twin serve: warning: listening {where} (not loopback); {what}",
              file=sys.stderr, flush=True)


def list_recordings(folder: Path | None) -> list[str]:
    """Recording directories (with a meta.json) directly inside ``folder``, newest first."""
    if folder is None or not folder.is_dir():
        return []
    found = [p for p in folder.iterdir() if (p / "meta.json").is_file()]
    return [str(p) for p in sorted(found, key=lambda p: p.stat().st_mtime, reverse=True)]
