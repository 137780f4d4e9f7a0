"""The GUI folders of the control panel: Plant, Flywheel, Controller, Sensors, Estimators, Sizing.

Every input goes through a :class:`~rwp_twin.dashboard.inputs.Guard` to a
:class:`~rwp_twin.dashboard.session.Session` setter: the value is checked,
derived quantities recomputed and the loop asked to take it; a refusal at any
step puts the input back and shows the reason under the folder. viser keeps
every input in sync across browsers, and the read-only text (K, m_r, J_r,
θ0 max) is redrawn from the session after each accepted change.
"""

from __future__ import annotations

import math
import threading
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import viser

from rwp_twin.control.pendulum_sensor import PENDULUM_SENSORS
from rwp_twin.dashboard.estop import EstopButton, Notify
from rwp_twin.dashboard.flywheel import DIAMETER_RANGE, MATERIALS, THICKNESS_RANGE
from rwp_twin.dashboard.inputs import Guard, StatusLine
from rwp_twin.dashboard.link import LoopStatus, reports_accelerometers
from rwp_twin.dashboard.readouts import poles_line, tilt_budget
from rwp_twin.dashboard.session import GAIN_MODES, MAX_BIAS, MAX_KICK, MAX_NOISE, Session
from rwp_twin.errors import UserError, Warned
from rwp_twin.estimators import ESTIMATOR_NAMES, estimator_options
from rwp_twin.params import PRESETS, Params
from rwp_twin.runtime.tunables import (
    MAX_CPR,
    MAX_SWING_GAIN,
    MAX_TARGET_FACTOR,
    MAX_WEIGHT,
    MIN_CURRENT_LIMIT,
    MIN_R,
    MIN_TILT_LIMIT,
)

BACKEND_LABELS = {"sim": "simulated plant", "can": "CAN rig"}
"""Backend id → what the Plant panel and the scene call it."""
BackendSwitch = Callable[[str], str]
"""Switch the dashboard to backend 'sim' or 'can' (or, for the parameters dropdown, to a
preset by name); returns a report or raises UserError."""
CUSTOM_PARAMS = "(from a parameter file)"
"""The parameters dropdown's entry for parameters that are no preset."""


def preset_name(params: Params) -> str:
    """The preset whose parameters are ``params``, else :data:`CUSTOM_PARAMS`."""
    return next((name for name, make in PRESETS.items() if make() == params), CUSTOM_PARAMS)


def drive_watchdog_warning(rig_file: str | None) -> str:
    """Why the drive of the rig in ``rig_file`` (a path or a shipped rig's name) keeps its
    last current when the twin dies ('' when a drive-side watchdog stops it, or no rig).

    The supervisor's cut-offs live in the loop process: a drive with no watchdog of its
    own (ODrive ``watchdog_timeout = 0``; a CANopen drive whose consumer heartbeat is off,
    ``watchdog_timeout = 0`` or no host heartbeat) keeps driving after a crash or kill -9.
    """
    if not rig_file:
        return ""
    from rwp_twin.can.rig import load_rig  # the CAN stack loads only for a rig

    try:
        rig = load_rig(rig_file)
    except Exception as exc:  # the loop runs it, so it loaded once: say what failed now
        return f"cannot read the rig file {rig_file} to check the drive's watchdog ({exc})"
    if not rig.drive_watchdog_off:  # the rig's own rule, the same one the CLI warns by
        return ""
    name = Path(rig.path).name
    consequence = ("if the twin dies (a crash, kill -9, a hung machine) the drive keeps the "
                   "last current: keep the power switch within reach")
    if rig.wheel.watchdog_timeout <= 0:
        return f"no drive-side watchdog ({name}: [wheel] watchdog_timeout = 0); {consequence}"
    return (f"no drive-side watchdog ({name}: [canopen] host_heartbeat_period = 0, so "
            f"the drive's consumer heartbeat is off); {consequence}")


def _no_preset_switch(name: str) -> str:
    raise UserError(f"parameters {name}: this dashboard cannot restart the loop; start "
                    f"`rwp-twin serve --preset {name}`")


def _vector(values: Any) -> str:
    return "(" + ", ".join(f"{v:.4g}" for v in values) + ")"


BIAS_STEP = 0.0005
"""Step of the bias slider [rad]."""
DIAMETER_STEP, DIAMETER_DIGITS = 0.0001, 4
"""Step [m] of the diameter slider, and the decimals it shows and takes."""


def _floor_to(value: float, step: float) -> float:
    """``value`` rounded down to a multiple of ``step`` (a bound must not grow by rounding)."""
    return round(math.floor(value / step + 1e-9) * step, 10)


def _rounded(values: Any) -> tuple[float, ...]:
    """Values to 9 significant digits (0.3·3 shows as 0.9, not 0.8999999999999999)."""
    return tuple(float(f"{v:.9g}") for v in values)


def _holding(value: float, low: float, high: float) -> tuple[float, float]:
    """An input's (min, max): [low, high] widened to hold ``value``, the value in force."""
    return min(low, value), max(high, value)


class Panels:
    """All folders; :meth:`show_status` is the only call made after construction."""

    def __init__(self, gui: viser.GuiApi, session: Session, switch_backend: BackendSwitch,
                 switch_preset: BackendSwitch | None = None,
                 notify_all: Notify | None = None) -> None:
        self.gui = gui
        self._notify_all = notify_all
        """Where a failed E-STOP is announced (every browser); None: the clicking one."""
        self.session = session
        self._switch_backend = switch_backend
        self._switch_preset = switch_preset or _no_preset_switch
        self.guards: dict[str, Guard] = {}
        self.folders: dict[str, Any] = {}
        """Folder handles by key (another module adds its rows to one: the rig picker)."""
        self._lock = threading.RLock()
        self.inputs: dict[str, Any] = {}
        """Input handles by a stable key (tests and the browser test use these)."""
        self.watchdog_warning = drive_watchdog_warning(getattr(session.link, "rig_file", None))
        """What a rig without a drive-side watchdog means ('' otherwise): said at every arm."""
        self._build_plant()
        self._build_flywheel()
        self._build_controller()
        self._build_sensors()
        self._build_estimators()
        self._build_sizing()
        self._refresh_derived()
        self._show_backend(session.link.backend)

    def _folder(self, key: str, label: str, expand: bool = True) -> tuple[Any, Guard]:
        folder = self.gui.add_folder(label, expand_by_default=expand)
        with folder:
            guard = Guard(StatusLine(self.gui, order=1000.0), self._lock)
        self.guards[key] = guard
        self.folders[key] = folder
        return folder, guard

    def _bind(self, guard: Guard, key: str, handle: Any, accept: Callable[[Any], str]) -> None:
        self.inputs[key] = handle

        def accept_and_refresh(value: Any) -> str:
            report = accept(value)
            self._refresh_derived()
            self._clear_other_status(guard)
            return report

        guard.bind(handle, accept_and_refresh)

    def _clear_other_status(self, guard: Guard) -> None:
        """An accepted change makes the other folders' last messages stale (a K quoted by
        the Flywheel folder before a Q change): they are cleared, this one's is shown."""
        for other in self.guards.values():
            if other is not guard:
                other.status.clear()

    # --- Plant ------------------------------------------------------------------------------

    def _build_plant(self) -> None:
        folder, guard = self._folder("plant", "Plant")
        s = self.session
        with folder:
            backend = self.gui.add_dropdown("backend", tuple(BACKEND_LABELS.values()),
                                            initial_value=BACKEND_LABELS[s.link.backend])
            self._bind(guard, "backend", backend, lambda v: self._switch_backend(
                {label: key for key, label in BACKEND_LABELS.items()}.get(v, v)))
            current = preset_name(s.link.params)
            names = tuple(PRESETS) + ((CUSTOM_PARAMS,) if current == CUSTOM_PARAMS else ())
            params = self.gui.add_dropdown("parameters", names, initial_value=current)
            self._bind(guard, "parameters", params, self._choose_preset)
            self.connection = self.gui.add_markdown("")
            buttons = (("arm", "Arm", "green"), ("disarm", "Disarm", "gray"),
                       ("reset", "Reset", None), ("kick", "Kick", None))
            for name, label, color in buttons:
                button = self.gui.add_button(label, color=color)
                self.inputs[f"button_{name}"] = button
                guard.bind_button(button, self._command(name))
            tilt = s.link.tilt_limit
            self.inputs["reset_tilt"] = self.gui.add_number(
                "reset tilt θ0 [rad]", min(0.05, tilt / 2), min=-tilt, max=tilt, step=0.01)
            self.inputs["kick_impulse"] = self.gui.add_number(
                "kick impulse [N·m·s]", 0.01, min=-MAX_KICK, max=MAX_KICK, step=0.001)
            for where in ("upright", "hanging"):
                button = self.gui.add_button(f"Reset to {where}")
                self.inputs[f"button_reset_{where}"] = button
                guard.bind_button(button, lambda where=where: s.reset_to(where))
            self.envelope_text = self.gui.add_markdown("")
            self._build_swing_up(guard)
        # E-STOP sits outside the folder, right under the badge and banner (created before
        # the Plant folder, so of lower order): at the top of every page, visible without
        # scrolling on a phone's bottom sheet too (issue 22 item 10). Apart from every other
        # input: no shared lock, no pool; a failed send is said in the Plant folder's line.
        estop = self.gui.add_button("E-STOP", color="red", icon=viser.Icon.HAND_STOP,
                                    order=folder.order - 0.5,
                                    hint="latch zero current now (Reset releases it)")
        self.inputs["button_estop"] = estop
        self.estop = EstopButton(estop, s.link.estop, guard.status, self._notify_all)

    def _build_swing_up(self, guard: Guard) -> None:
        """The Swing-up button: pump from wherever the pendulum is, catch, balance, and pump
        again after a fall (docs/swing-up.md); the mode is shown on the scene."""
        s = self.session
        button = self.gui.add_button("Swing-up", color="blue")
        self.inputs["button_swing_up"] = button
        guard.bind_button(button, s.swing_up)
        tun = s.tunables
        gain = self.gui.add_number("swing-up gain [A·s³/rad³]", s.prepared.controller.law.gain,
                                   min=0.0, max=MAX_SWING_GAIN, step=0.001)
        self._bind(guard, "swing_gain", gain, lambda v: s.set_swing_up("swing_gain", v))
        target = self.gui.add_number("target energy η", tun.swing_target, min=0.0,
                                     max=MAX_TARGET_FACTOR, step=0.001)
        self._bind(guard, "swing_target", target, lambda v: s.set_swing_up("swing_target", v))
        margin = self.gui.add_number("catch margin", tun.catch_margin, min=0.0, max=0.95,
                                     step=0.05)
        self._bind(guard, "catch_margin", margin, lambda v: s.set_swing_up("catch_margin", v))

    def _choose_preset(self, name: Any) -> str:
        if name not in PRESETS:
            raise UserError(f"parameters: {name!r} is not one of {', '.join(PRESETS)}")
        return self._switch_preset(name)

    def _command(self, name: str) -> Callable[[], str]:
        def run() -> str:
            value, clamped = 0.0, ""
            if name in ("reset", "kick"):
                value, clamped = self._clamped(name)
            report = self.session.command(name, value)
            if clamped:
                return Warned(report, clamped)
            if name == "arm" and self.watchdog_warning:
                return Warned(report, self.watchdog_warning.upper()[:1] + self.watchdog_warning[1:])
            return report
        return run

    def _clamped(self, name: str) -> tuple[float, str]:
        """The reset tilt or kick typed, clamped to what the configuration in force takes,
        and what the clamp did ('' when nothing): the browser does not clamp these inputs
        (it would, silently), so the one who typed 3.14 hears that 3.14 was not used."""
        key, label, unit = (("reset_tilt", "reset tilt θ0", "rad") if name == "reset"
                            else ("kick_impulse", "kick impulse", "N·m·s"))
        handle = self.inputs[key]
        typed = float(handle.value)
        bound = _floor_to(self.session.reset_tilt_bound() if name == "reset"
                          else self.session.envelope().kick, 0.001)
        if not math.isfinite(typed) or abs(typed) <= bound:
            return typed, ""
        value = math.copysign(bound, typed)
        handle.value = value
        more = " (Reset to hanging puts the pendulum at π)" if name == "reset" else ""
        return value, (f"{label} {typed:g} {unit} was clamped to {value:g} {unit}, the most "
                       f"this configuration is known to ride out{more}")

    # --- Flywheel ---------------------------------------------------------------------------

    def _build_flywheel(self) -> None:
        folder, guard = self._folder("flywheel", "Flywheel")
        s = self.session
        fly = s.params.flywheel
        with folder:
            # Step 0.1 mm: viser shows and takes as many decimals as the step has, and the
            # rig's wheel is the disk of D = 0.1689 m (a step of 1 mm made it 0.169).
            diameter = self.gui.add_slider(
                "diameter D [m]", min=DIAMETER_RANGE[0], max=DIAMETER_RANGE[1],
                step=DIAMETER_STEP, initial_value=float(np.clip(
                    round(fly.display_diameter, DIAMETER_DIGITS), *DIAMETER_RANGE)))
            self._bind(guard, "diameter", diameter, lambda v: s.set_flywheel(diameter=v))
            thickness = self.gui.add_number(
                "thickness [m]", round(s.thickness, 4), min=THICKNESS_RANGE[0],
                max=THICKNESS_RANGE[1], step=0.001)
            self._bind(guard, "thickness", thickness, lambda v: s.set_flywheel(thickness=v))
            material = self.gui.add_dropdown("material", tuple(MATERIALS),
                                             initial_value=s.material)
            self._bind(guard, "material", material, lambda v: s.set_flywheel(material=v))
            self.flywheel_text = self.gui.add_markdown("")

    # --- Controller -------------------------------------------------------------------------

    def _build_controller(self) -> None:
        folder, guard = self._folder("controller", "Controller")
        s = self.session
        c, tun = s.prepared.controller, s.tunables
        with folder:
            mode = self.gui.add_dropdown("gains", GAIN_MODES, initial_value=s.gain_mode)
            self._bind(guard, "gain_mode", mode, s.set_gain_mode)
            q = self.gui.add_vector3("Q diag (θ, θ̇, θ̇r)", _rounded(tun.Q),
                                     min=(0.0, 0.0, 0.0), step=0.01)
            self._bind(guard, "q", q, s.set_q)
            r = self.gui.add_number("R [1/A²]", tun.R, min=MIN_R, max=MAX_WEIGHT, step=0.01)
            self._bind(guard, "r", r, s.set_r)
            k = self.gui.add_vector3("K direct", c.K, step=0.01)
            self._bind(guard, "k", k, s.set_direct_gains)
            # Ranges hold the value in force: viser refuses an initial value outside them,
            # and a loop may run with a clamp or cut-off below the usual minimum.
            low, high = _holding(c.max_current, MIN_CURRENT_LIMIT, s.link.max_current)
            limit = self.gui.add_number("current limit [A]", c.max_current, min=low,
                                        max=high, step=0.1)
            self._bind(guard, "current_limit", limit, s.set_current_limit)
            low, high = _holding(c.tilt_limit, MIN_TILT_LIMIT, s.link.tilt_limit)
            tilt = self.gui.add_number("tilt cut-off [rad]", c.tilt_limit, min=low,
                                       max=high, step=0.01)
            self._bind(guard, "tilt_cutoff", tilt, s.set_tilt_cutoff)
            compensation = self.gui.add_checkbox("friction compensation",
                                                 tun.friction_compensation)
            self._bind(guard, "friction_compensation", compensation,
                       s.set_friction_compensation)
            self.controller_text = self.gui.add_markdown("")
            preset = self.gui.add_button("Reset to preset")
            self.inputs["button_reset_preset"] = preset
            guard.bind_button(preset, self._reset_to_preset)

    def _reset_to_preset(self) -> str:
        report = self.session.reset_to_preset()
        self.sync()
        self._clear_other_status(self.guards["controller"])
        return report

    # --- Sensors ----------------------------------------------------------------------------

    def _build_sensors(self) -> None:
        folder, guard = self._folder("sensors", "Sensors (simulated)")
        s = self.session
        tun = s.tunables
        with folder:
            bias = self.gui.add_slider("bias δ [rad]", min=-MAX_BIAS, max=MAX_BIAS, step=BIAS_STEP,
                                       initial_value=float(tun.sensor_bias))
            self._bind(guard, "bias", bias, s.set_bias)
            noise = self.gui.add_number("noise σ [rad]", float(tun.noise_std), min=0.0,
                                        max=MAX_NOISE, step=1e-4)
            self._bind(guard, "noise", noise, s.set_noise)
            # Float inputs: viser casts a browser's value to the input's type, and int() would
            # silently truncate a typed 10.5 that the session should refuse.
            pcpr = self.gui.add_number("pendulum encoder [counts/rev]", float(tun.pendulum_cpr),
                                       min=0, max=MAX_CPR, step=1)
            self._bind(guard, "pendulum_cpr", pcpr, lambda v: s.set_resolution("pendulum", v))
            wcpr = self.gui.add_number("wheel encoder [counts/rev]", float(tun.wheel_cpr),
                                       min=0, max=MAX_CPR, step=1)
            self._bind(guard, "wheel_cpr", wcpr, lambda v: s.set_resolution("wheel", v))
            # The pendulum's angle sensor (docs/accelerometers.md): live, through the tunables.
            sensor = self.gui.add_dropdown("pendulum sensor", PENDULUM_SENSORS,
                                           initial_value=tun.pendulum_sensor)
            self._bind(guard, "pendulum_sensor", sensor, s.set_pendulum_sensor)
            self.sensors_text = self.gui.add_markdown("")

    # --- Estimators -------------------------------------------------------------------------

    def _build_estimators(self) -> None:
        folder, guard = self._folder("estimators", "Estimators")
        s = self.session
        opts = dict(s.tunables.estimator_options)
        with folder:
            name = self.gui.add_dropdown("estimator", tuple(ESTIMATOR_NAMES),
                                         initial_value=s.tunables.estimator)
            self._bind(guard, "estimator", name, lambda v: s.set_estimator(v))
            alpha = self.gui.add_number("α", float(opts.get("alpha", 0.75)), min=0.5, max=1.0,
                                        step=0.01)
            self._bind(guard, "alpha", alpha, lambda v: s.set_estimator(alpha=v))
            gains = self.gui.add_vector2("HOMD k (k1, k2)", tuple(opts.get("gains", (7.0, 12.0))),
                                         step=0.1)
            self._bind(guard, "homd_gains", gains, lambda v: s.set_estimator(gains=tuple(v)))
            bias_gain = self.gui.add_number("bias gain L", float(opts.get("bias_gain", -0.033)),
                                            step=0.001)
            self._bind(guard, "bias_gain", bias_gain, lambda v: s.set_estimator(bias_gain=v))
            observer = self.gui.add_vector3(
                "observer L (l1, l2, l3)",
                tuple(opts.get("observer_gains", (546.0, 1100.0, -508.0))), step=1.0)
            self._bind(guard, "observer_gains", observer,
                       lambda v: s.set_estimator(observer_gains=tuple(v)))
            reset = self.gui.add_button("Reset estimator")
            self.inputs["button_reset_estimator"] = reset
            guard.bind_button(reset, lambda: s.command("reset_estimator"))

    # --- Sizing -----------------------------------------------------------------------------

    def _build_sizing(self) -> None:
        folder = self.gui.add_folder("Sizing", expand_by_default=False)
        with folder:
            self.sizing_text = self.gui.add_markdown("")
            self.sizing_plot = self.gui.add_uplot(
                data=(np.array([0.0, 1.0]),) + (np.zeros(2),) * 3,
                series=({"label": "D [m]"},
                        {"label": "θ0 linear", "stroke": "#1f77b4", "width": 1.5},
                        {"label": "θ0 nonlinear", "stroke": "#ff7f0e", "width": 1.5,
                         "dash": [6, 4]},
                        {"label": "this wheel", "stroke": "#d62728", "width": 0,
                         "points": {"show": True, "size": 9, "fill": "#d62728"}}),
                title="max recoverable tilt θ0 [rad] vs diameter",
                scales={"x": {"time": False}, "y": {"range": (0.0, 1.0)}},
                aspect=1.6,
            )

    # --- read-only text ---------------------------------------------------------------------

    def _refresh_derived(self) -> None:
        s = self.session
        params, controller = s.params, s.prepared.controller
        fw = params.flywheel
        curve = s.sizing()
        explicit = " (mass and inertia from the parameters)" if fw.inertia is not None else ""
        self.flywheel_text.content = (
            f"m_r = {fw.total_mass:.3f} kg, J_r = {fw.total_inertia:.3e} kg·m²{explicit}  \n"
            f"what this wheel could catch at best: {curve.current_nonlinear:.3f} rad "
            "(the tilt budget in the Plant folder says what that means)")
        limits = s.link.limits
        self.controller_text.content = (
            f"K = {_vector(controller.K)}  \n"
            f"{poles_line(params, controller.K, 1.0 / s.link.dt)}  \n"
            f"−k1/k3 = {s.wheel_speed_per_bias:.4g} (rad/s)/rad  \n"
            f"supervisor (fixed for this loop): |I| ≤ {limits.max_current:g} A, "
            f"|θ| ≤ {limits.tilt_limit:g} rad, |θ̇r| ≤ {limits.wheel_speed_limit:g} rad/s")
        self._show_gain_inputs()
        self._show_estimator_inputs()
        self._show_sizing(curve)
        self._show_envelope()

    def _show_envelope(self) -> None:
        """Bound the reset tilt and the kick by what the configuration in force survives;
        mark that bound on the bias slider, whose larger values apply with a warning."""
        env = self.session.envelope()
        self.inputs["bias"].hint = (f"|δ| ≤ {env.bias:.3g} rad is ridden out; a larger bias "
                                    "is applied with a warning (the pendulum may topple)")
        tilt, kick = self.inputs["reset_tilt"], self.inputs["kick_impulse"]
        # No min/max in the browser: it would clamp a typed value silently; the click clamps
        # it and says so (_clamped). The bound is in the hint.
        tilt.min = tilt.max = kick.min = kick.max = None
        tilt.hint = (f"|θ0| ≤ {_floor_to(env.tilt, 0.001):g} rad; a larger value is clamped, "
                     "and the status line says so")
        kick.hint = (f"|impulse| ≤ {_floor_to(env.kick, 0.001):g} N·m·s; a larger value is "
                     "clamped, and the status line says so")
        for handle, bound in ((tilt, env.tilt), (kick, env.kick)):
            if abs(handle.value) > bound:  # a default beyond the new bound: offer the bound
                handle.value = math.copysign(_floor_to(bound, 0.001), handle.value)
        controller = self.session.prepared.controller
        budget = tilt_budget(
            caught=_floor_to(self.session.reset_tilt_bound(), 0.001),
            holdable=env.holdable_tilt, max_current=controller.max_current,
            cutoff=controller.tilt_limit, supervisor_cutoff=self.session.link.tilt_limit,
            recoverable=self.session.sizing().current_nonlinear)
        self.envelope_text.content = (
            f"{budget}\n\nThis configuration also rides out a kick ≤ {env.kick:.3g} N·m·s and "
            f"an encoder bias |δ| ≤ {env.bias:.3g} rad; a larger bias (a fact of the sensor) "
            "is applied with a warning, as it may topple the pendulum; −δ·k1/k3 reaches the "
            f"wheel-speed limit at |δ| = {env.bias_at_wheel_limit:.3g} rad.")

    def _show_gain_inputs(self) -> None:
        s = self.session
        lqr = s.gain_mode == GAIN_MODES[0]
        self.inputs["q"].visible = lqr
        self.inputs["r"].visible = lqr
        self.inputs["k"].visible = not lqr
        guard = self.guards["controller"]
        guard.set(self.inputs["k"], tuple(s.gains))
        guard.set(self.inputs["gain_mode"], s.gain_mode)
        guard.set(self.inputs["q"], _rounded(s.tunables.Q))
        guard.set(self.inputs["r"], s.tunables.R)

    def _show_estimator_inputs(self) -> None:
        allowed = set(estimator_options(self.session.tunables.estimator))
        for key, option in (("alpha", "alpha"), ("homd_gains", "gains"),
                            ("bias_gain", "bias_gain"), ("observer_gains", "observer_gains")):
            self.inputs[key].visible = option in allowed

    def _show_sizing(self, curve: Any) -> None:
        marker = np.full(len(curve.diameters), np.nan)
        marker[curve.current_index] = curve.current_nonlinear
        top = float(np.nanmax(np.concatenate((curve.linear, curve.nonlinear))))
        # A fixed y range: uPlot's autoscale turns NaN (the marker's gaps) into an empty plot.
        self.sizing_plot.scales = {"x": {"time": False}, "y": {"range": (0.0, 1.1 * top)}}
        self.sizing_plot.data = (curve.diameters, np.nan_to_num(curve.linear),
                                 curve.nonlinear, marker)
        best = int(np.nanargmax(curve.nonlinear))
        self.sizing_text.content = (
            f"this wheel: D = {curve.current_diameter:.3f} m, θ0 = "
            f"{curve.current_nonlinear:.3f} rad; best disk: D = {curve.diameters[best]:.3f} m, "
            f"θ0 = {curve.nonlinear[best]:.3f} rad")

    def sync(self) -> None:
        """Show the session's values in every input (after another client changed the loop)."""
        s = self.session
        tun, controller, fly = s.tunables, s.prepared.controller, s.params.flywheel
        opts = dict(tun.estimator_options)
        values = {
            ("flywheel", "diameter"): round(fly.display_diameter, DIAMETER_DIGITS),
            ("flywheel", "thickness"): round(fly.thickness or s.thickness, 4),
            ("flywheel", "material"): s.material,
            ("controller", "current_limit"): controller.max_current,
            ("controller", "tilt_cutoff"): controller.tilt_limit,
            ("sensors", "bias"): tun.sensor_bias,
            ("sensors", "noise"): tun.noise_std,
            ("sensors", "pendulum_cpr"): float(tun.pendulum_cpr),
            ("sensors", "wheel_cpr"): float(tun.wheel_cpr),
            ("sensors", "pendulum_sensor"): tun.pendulum_sensor,
            ("plant", "swing_gain"): controller.law.gain,
            ("plant", "swing_target"): tun.swing_target,
            ("plant", "catch_margin"): tun.catch_margin,
            ("estimators", "estimator"): tun.estimator,
            ("estimators", "alpha"): float(opts.get("alpha", 0.75)),
            ("estimators", "bias_gain"): float(opts.get("bias_gain", -0.033)),
        }
        for (folder, key), value in values.items():
            self.guards[folder].set(self.inputs[key], value)
        self._show_gain_inputs()  # Q, R, K and the gain mode (Reset to preset changes them)
        self._refresh_derived()

    # --- status -----------------------------------------------------------------------------

    def _show_backend(self, backend: str) -> None:
        simulated = backend == "sim"
        for key in ("bias", "noise", "pendulum_cpr", "wheel_cpr", "diameter", "thickness",
                    "material", "kick_impulse", "button_kick", "parameters"):
            self.inputs[key].disabled = not simulated
        # A rig whose file has no [accelerometers] has only its encoder to choose.
        self.inputs["pendulum_sensor"].disabled = not reports_accelerometers(self.session.link)
        self.sensors_text.content = (
            "Resolution 0 = an ideal encoder; every change applies from the plant's next reading."
            if simulated else
            "Read-only on the CAN rig: its real encoders decide bias, noise and resolution "
            "(shown: the rig parameters' [sensors] entries, used only to simulate it).")

    def show_status(self, status: LoopStatus) -> None:
        """Connection, loop and drive state in the Plant folder."""
        link = "connected" if status.connected else "**not connected**"
        fault = f" — **{status.fault}**" if status.fault else ""
        watchdog = f"  \n**⚠ {self.watchdog_warning}.**" if self.watchdog_warning else ""
        self.connection.content = (
            f"{BACKEND_LABELS.get(status.backend, status.backend)} · loop {link}, "
            f"{status.state} · supervisor **{status.mode}**{fault}  \n{status.detail}{watchdog}")
