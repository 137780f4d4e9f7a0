"""The dashboard's state of what the user asked for, and how a change reaches the loop.

One :class:`Session` per dashboard process, shared by every browser: the GUI
callbacks call its ``set_*`` methods. Each checks the value, builds the next
:class:`~rwp_twin.runtime.tunables.Tunables` snapshot, has the link prepare
it (the LQR design and the estimator's own checks run there) and send it; the
session commits only once the loop acknowledged. Each returns a one-line
report or raises :class:`~rwp_twin.errors.UserError` saying why nothing changed.
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Sequence
from typing import Any

from rwp_twin import checks as check
from rwp_twin.control.pendulum_sensor import PENDULUM_SENSORS
from rwp_twin.dashboard.envelope import Envelope, envelope
from rwp_twin.dashboard.flywheel import (
    DEFAULT_THICKNESS,
    DIAMETER_RANGE,
    MATERIALS,
    THICKNESS_RANGE,
    SizingCurve,
    material_of,
    sizing_curve,
)
from rwp_twin.dashboard.launch import DASHBOARD_ESTIMATOR
from rwp_twin.dashboard.link import LoopLink, reports_accelerometers
from rwp_twin.errors import UserError, Warned
from rwp_twin.estimators import ESTIMATOR_NAMES, estimator_options
from rwp_twin.params import Params
from rwp_twin.runtime.tunables import (
    MAX_CPR,
    MAX_WEIGHT,
    MIN_CURRENT_LIMIT,
    MIN_R,
    MIN_TILT_LIMIT,
    PreparedTunables,
    Tunables,
    model_params,
)

GAIN_MODES = ("LQR (Q, R)", "direct K")
"""How the controller gains are set."""
MAX_BIAS = 0.1
"""Largest simulated encoder bias |δ| offered [rad] (≈ 5.7°)."""
MAX_NOISE = 0.01
"""Largest simulated angle noise σ offered [rad]."""
MAX_KICK = 0.05
"""Largest kick impulse offered [N·m·s]."""
ENCODERS = ("pendulum", "wheel")
"""The simulated encoders whose resolution the Sensors folder sets."""
REARM_WAIT = 0.05
"""How long a re-arm after a reset waits before its second try [s] (a few loop ticks: the
supervisor refuses to arm before it has a reading of the reset plant)."""
HANGING = math.pi - 1e-9
"""Where *Reset to hanging* puts the pendulum [rad]: at rest straight down, just inside the
loop's (−π, π) for a reset (as ``rwp_twin.sim.trials.HANGING``)."""


def _fmt_vector(values: Sequence[float]) -> str:
    return "(" + ", ".join(f"{v:.4g}" for v in values) + ")"


def _within_supervisor(label: str, value: Any, low: float, bound: float, unit: str) -> float:
    """A controller limit in [``low``, ``bound``], ``bound`` being the supervisor's."""
    number = check.number(label, value)
    if number > bound:
        raise UserError(f"{label}: {number:g} {unit} is looser than the supervisor's {bound:g} "
                        f"{unit} (fixed for this loop; the controller may only tighten it)")
    return check.in_range(label, number, low, bound, unit)


class Session:
    """See the module docstring. Thread-safe: browser callbacks come from a thread pool."""

    def __init__(self, link: LoopLink) -> None:
        self._link = link
        self._lock = threading.RLock()
        fly = self.params.flywheel
        self._thickness = fly.thickness or DEFAULT_THICKNESS
        self._material = material_of(fly.density)
        self._curve: SizingCurve | None = None
        self._envelope: tuple[tuple[Any, ...], Envelope] | None = None

    # --- what is in force -----------------------------------------------------------------

    @property
    def link(self) -> LoopLink:
        """The loop this session drives."""
        return self._link

    @property
    def prepared(self) -> PreparedTunables:
        """The snapshot the loop acknowledged last, with its K and model parameters."""
        return self._link.tunables

    @property
    def tunables(self) -> Tunables:
        """The tunables in force."""
        return self.prepared.tunables

    @property
    def params(self) -> Params:
        """The rig parameters in force (flywheel overrides applied)."""
        return self.prepared.params

    @property
    def gain_mode(self) -> str:
        """'LQR (Q, R)' when K is designed from the weights, else 'direct K'."""
        return GAIN_MODES[0] if self.tunables.K is None else GAIN_MODES[1]

    @property
    def gains(self) -> tuple[float, float, float]:
        """K in force [A/rad, A·s/rad, A·s/rad]."""
        return self.prepared.controller.K

    @property
    def thickness(self) -> float:
        """Disk thickness offered for flywheel edits [m]."""
        return self._thickness

    @property
    def material(self) -> str:
        """Disk material offered for flywheel edits."""
        return self._material

    @property
    def wheel_speed_per_bias(self) -> float:
        """−k1/k3: steady wheel speed per radian of encoder bias [(rad/s)/rad] (seed §3.3)."""
        k = self.gains
        return -k[0] / k[2] if k[2] != 0 else math.nan

    def sizing(self) -> SizingCurve:
        """Max recoverable tilt versus diameter for the current disk family (cached)."""
        with self._lock:
            if self._curve is None:
                density = MATERIALS[self._material]
                self._curve = sizing_curve(self.params, self._thickness, density)
            return self._curve

    def envelope(self) -> Envelope:
        """The disturbances the configuration in force survives (recomputed when it changes)."""
        with self._lock:
            controller, limits = self.prepared.controller, self._link.limits
            key = (self.params, self.gains, controller.max_current, controller.tilt_limit,
                   limits.wheel_speed_limit)
            if self._envelope is None or self._envelope[0] != key:
                self._envelope = key, envelope(
                    self.params, self.gains, controller.max_current, controller.tilt_limit,
                    limits.wheel_speed_limit, max_bias=MAX_BIAS, max_kick=MAX_KICK)
            return self._envelope[1]

    def _beyond_envelope(self, label: str, value: float, bound: float, unit: str) -> str:
        """Why the configuration in force may not survive this disturbance ('' if it will)."""
        if abs(value) <= bound:
            return ""
        env, limit = self.envelope(), self.prepared.controller.max_current
        # "may": the bound offered is a margin below the largest disturbance the clamped
        # simulation survives (dashboard/envelope.py), so a value just past it may survive.
        return (f"{label}: {value:g} {unit} may topple the pendulum; this configuration is "
                f"known to ride out |{label.split()[-1]}| ≤ {bound:.3g} {unit} ({limit:g} A "
                f"holds at most {env.holdable_tilt:.3g} rad of tilt)")

    def _within_envelope(self, label: str, value: float, bound: float, unit: str) -> None:
        """Refuse a disturbance the configuration in force would not survive, saying why."""
        reason = self._beyond_envelope(label, value, bound, unit)
        if reason:
            raise UserError(reason)

    # --- applying a change ------------------------------------------------------------------

    def _apply(self, **changes: Any) -> PreparedTunables:
        """Send the tunables in force with ``changes``; the link commits once acknowledged."""
        return self._link.apply(self.tunables.replace(**changes))

    def _stable(self, label: str, params: Params, k: Any) -> tuple[float, float, float]:
        """``k`` if bounded and stable sampled at the running loop's rate."""
        rate = 1.0 / self._link.dt
        return check.stable_gains(label, k, params.a1, params.b1, params.b2, rate)

    def _require_sim(self, what: str) -> None:
        if self._link.backend != "sim":
            raise UserError(f"{what}: the CAN rig's hardware is real; this is a simulation "
                            "setting (change the rig's parameter file instead)")

    # --- flywheel ---------------------------------------------------------------------------

    def set_flywheel(self, diameter: Any = None, thickness: Any = None,
                     material: Any = None) -> str:
        """Replace the wheel by a solid disk on the hub; the loop re-derives its model and
        (in LQR mode) redesigns K, and the simulated plant takes the new wheel."""
        with self._lock:
            self._require_sim("flywheel")
            fly = self.params.flywheel
            d = check.in_range("diameter D", fly.display_diameter if diameter is None
                               else diameter, *DIAMETER_RANGE, "m")
            t = check.in_range("thickness", self._thickness if thickness is None
                               else thickness, *THICKNESS_RANGE, "m")
            m = check.choice("material", self._material if material is None else material,
                             tuple(MATERIALS))
            disk = {"diameter": d, "thickness": t, "density": MATERIALS[m],
                    "mass": None, "inertia": None}
            candidate = self.tunables.replace(flywheel=disk)
            if candidate.K is not None:
                self._stable("K direct", model_params(self._link.params, candidate), candidate.K)
            prepared = self._link.apply(candidate)
            self._thickness, self._material = t, m
            self._curve = None  # the family and/or the current wheel's point moved
            fw = prepared.params.flywheel
            return (f"D = {d:.3f} m, {t * 1e3:.0f} mm {m}: m_r = {fw.total_mass:.3f} kg, "
                    f"J_r = {fw.total_inertia:.3e} kg·m², K = {_fmt_vector(self.gains)}")

    # --- controller -------------------------------------------------------------------------

    def set_gain_mode(self, mode: Any) -> str:
        """'LQR (Q, R)' designs K from the weights; 'direct K' freezes the K in force."""
        with self._lock:
            mode = check.choice("gains", mode, GAIN_MODES)
            direct = None if mode == GAIN_MODES[0] else self.gains
            self._apply(K=direct)
            return f"{mode}: K = {_fmt_vector(self.gains)}"

    def set_q(self, q: Any) -> str:
        """LQR weights on (θ, θ̇, θ̇_r), each ≥ 0 (the design rejects an unstabilisable Q)."""
        with self._lock:
            weights = tuple(check.in_range(f"Q[{i + 1}]", v, 0.0, MAX_WEIGHT)
                            for i, v in enumerate(q))
            if len(weights) != 3:
                raise UserError(f"Q: expected 3 weights, got {len(weights)}")
            self._apply(Q=weights, K=None)
            return f"Q = {_fmt_vector(weights)}: K = {_fmt_vector(self.gains)}"

    def set_r(self, r: Any) -> str:
        """LQR weight on the current [1/A²], > 0."""
        with self._lock:
            weight = check.in_range("R", r, MIN_R, MAX_WEIGHT)
            self._apply(R=weight, K=None)
            return f"R = {weight:g}: K = {_fmt_vector(self.gains)}"

    def set_direct_gains(self, k: Any) -> str:
        """K typed directly; the loop it closes must be stable at the loop's rate under ZOH."""
        with self._lock:
            gains = self._stable("K direct", self.params, k)
            self._apply(K=gains)
            return f"K = {_fmt_vector(self.gains)} (direct)"

    def set_current_limit(self, limit: Any) -> str:
        """Controller clamp on |I| [A], up to the supervisor's (fixed for the loop's life)."""
        with self._lock:
            value = _within_supervisor("current limit", limit, MIN_CURRENT_LIMIT,
                                       self._link.max_current, "A")
            self._apply(max_current=value)
            return f"current limit {value:g} A"

    def set_tilt_cutoff(self, cutoff: Any) -> str:
        """Controller tilt cut-off [rad], up to the supervisor's (fixed for the loop's life)."""
        with self._lock:
            value = _within_supervisor("tilt cut-off", cutoff, MIN_TILT_LIMIT,
                                       self._link.tilt_limit, "rad")
            self._apply(tilt_limit=value)
            return f"tilt cut-off {value:g} rad"

    # --- sensors ----------------------------------------------------------------------------

    def set_bias(self, bias: Any) -> str:
        """Simulated pendulum encoder bias δ [rad] within ±MAX_BIAS.

        A bias is a fact of the sensor, not a command, so one beyond what the configuration
        in force survives is applied all the same (the simulated pendulum shows what it
        does), with a :class:`Warned` report that says so before the pendulum can fall.
        """
        with self._lock:
            self._require_sim("bias δ")
            value = check.in_range("bias δ", bias, -MAX_BIAS, MAX_BIAS, "rad")
            warning = self._beyond_envelope("bias δ", value, self.envelope().bias, "rad")
            self._apply(sensor_bias=value)
            report = (f"δ = {value:g} rad: expect θ̇r → −δ·k1/k3 = "
                      f"{value * self.wheel_speed_per_bias:.3g} rad/s without bias estimation")
            return Warned(report, warning) if warning else report

    def set_noise(self, noise_std: Any) -> str:
        """Simulated encoder noise σ [rad]."""
        with self._lock:
            self._require_sim("noise σ")
            value = check.in_range("noise σ", noise_std, 0.0, MAX_NOISE, "rad")
            self._apply(noise_std=value)
            return f"σ = {value:g} rad"

    def set_resolution(self, which: str, counts: Any) -> str:
        """Simulated resolution of the 'pendulum' or 'wheel' encoder [counts/rev], 0 = ideal;
        the plant's next reading is rounded to it."""
        with self._lock:
            which = check.choice("encoder", which, ENCODERS)
            label = f"{which} encoder"
            if self._link.backend != "sim":
                raise UserError(f"{label} resolution: the CAN rig's real encoders decide it; "
                                "this setting is for the simulated plant")
            value = check.whole_number(f"{label} [counts/rev]", counts, 0, MAX_CPR)
            self._apply(**{f"{which}_cpr": value})
            if value == 0:
                return f"{label}: ideal (no rounding)"
            return f"{label}: {value} counts/rev, a step of {2 * math.pi / value:.3g} rad"

    # --- estimator --------------------------------------------------------------------------

    def set_pendulum_sensor(self, sensor: Any) -> str:
        """What the loop's estimator measures the pendulum with: "encoder" or
        "accelerometers" (the simulated boards through the model-based observer, reset as
        at rest on the switch; docs/accelerometers.md)."""
        with self._lock:
            value = check.choice("pendulum sensor", sensor, PENDULUM_SENSORS)
            if value == "accelerometers" and not reports_accelerometers(self._link):
                raise UserError("pendulum sensor accelerometers: this loop's backend reports "
                                "no accelerometer readings (a CAN rig needs [accelerometers] "
                                "in its rig file: docs/can.md)")
            self._apply(pendulum_sensor=value)
            if value == "encoder":
                return "pendulum sensor: the encoder"
            return ("pendulum sensor: the accelerometers, through the model-based observer "
                    "(restarted as at rest: switch with the pendulum still)")

    def set_estimator(self, name: Any = None, **options: Any) -> str:
        """Switch estimator and/or change options; options the estimator lacks are dropped."""
        with self._lock:
            current = self.tunables
            name = check.choice("estimator", current.estimator if name is None else name,
                                tuple(ESTIMATOR_NAMES))
            allowed = set(estimator_options(name))
            bad = sorted(set(options) - allowed)
            if bad:
                raise UserError(f"estimator {name!r} has no option {bad[0]!r}")
            merged = {**dict(current.estimator_options), **options}
            kept = {key: value for key, value in merged.items() if key in allowed}
            self._apply(estimator=name, estimator_options=kept)
            shown = ", ".join(f"{k} = {v}" for k, v in options.items())
            return f"estimator {name}" + (f": {shown}" if shown else "")

    def reset_to_preset(self) -> str:
        """Every setting back to the defaults of the loop's parameters (the preset or file it
        was started on): wheel, gains, limits, sensors, estimator, swing-up; the plant and
        the arming are untouched."""
        with self._lock:
            params = self._link.params
            defaults = Tunables.defaults(params, estimator=DASHBOARD_ESTIMATOR)
            limits = self._link.limits
            defaults = defaults.replace(max_current=min(defaults.max_current, limits.max_current),
                                        tilt_limit=min(defaults.tilt_limit, limits.tilt_limit))
            self._link.apply(defaults)
            fly = params.flywheel
            self._thickness = fly.thickness or DEFAULT_THICKNESS
            self._material = material_of(fly.density)
            self._curve = None
            return f"every setting back to the defaults of the loop's parameters: K = " \
                   f"{_fmt_vector(self.gains)}"

    # --- commands ---------------------------------------------------------------------------

    def set_swing_up(self, name: str, value: Any) -> str:
        """A swing-up tunable: ``swing_gain`` [A·s³/rad³], ``swing_target`` (η) or
        ``catch_margin`` (fraction of the slab); the tunables' checks judge it."""
        if name not in ("swing_gain", "swing_target", "catch_margin"):
            raise UserError(f"swing-up: no tunable {name!r}")
        with self._lock:
            prepared = self._apply(**{name: value})
            return f"{name.replace('_', ' ')} {getattr(prepared.tunables, name):g}"

    def set_friction_compensation(self, on: Any) -> str:
        """Friction compensation in the current law on or off (the bearing's friction
        torque of the model at the estimated wheel speed, over k, added to the LQR's)."""
        with self._lock:
            prepared = self._apply(friction_compensation=on)
            state = "on" if prepared.tunables.friction_compensation else "off"
            return f"friction compensation {state}"

    def swing_up(self) -> str:
        """Swing up from wherever the pendulum is, and again after every fall: the tunables'
        after-fall policy becomes swing-up, then the loop switches and arms."""
        with self._lock:
            if self.tunables.after_fall != "swing-up":
                self._apply(after_fall="swing-up")
            return self._link.command("swing_up")

    def command(self, name: str, value: float = 0.0) -> str:
        """arm, disarm, estop, reset (tilt ``value`` [rad]), kick (``value`` [N·m·s]) or
        reset_estimator, passed to the loop, which acknowledges or refuses.

        ``estop`` takes no lock of the session's and goes over the link's own E-STOP
        connection: nothing in flight here may delay it."""
        if name == "estop":
            return self._link.estop()
        with self._lock:
            if name == "kick":
                self._require_sim("kick")
                value = check.in_range("kick impulse", value, -MAX_KICK, MAX_KICK, "N·m·s")
                self._within_envelope("kick impulse", value, self.envelope().kick, "N·m·s")
            if name == "reset":
                value = check.in_range("reset tilt θ0", value, -self._link.tilt_limit,
                                       self._link.tilt_limit, "rad")
                if self._link.backend == "sim":  # a rig's reset does not move the pendulum
                    self._within_envelope("reset tilt θ0", value, self.envelope().tilt, "rad")
                return self._reset_keeping_arm(value)
            return self._link.command(name, value)

    def _reset_keeping_arm(self, theta0: float) -> str:
        """Reset to ``theta0`` [rad]; a simulated loop that was armed is armed again at once,
        so that a Reset does not silently disarm a balancing pendulum (the loop's reset
        disarms); a rig that was armed stays disarmed, with a warning that says so."""
        was_armed = self._armed()
        report = self._link.command("reset", theta0)
        if not was_armed:
            return f"reset to θ0 = {theta0:g} rad: {report.split(': ', 1)[-1]}"
        if self._link.backend != "sim":  # on a real rig arming stays a person's act
            return Warned(f"reset to θ0 = {theta0:g} rad", "it was armed and is now disarmed: "
                          "on the CAN rig press Arm to arm it again")
        try:
            try:
                self._link.command("arm")
            except UserError:  # the loop may not have read the reset plant yet: once more
                time.sleep(REARM_WAIT)
                self._link.command("arm")
        except UserError as exc:
            return Warned(f"reset to θ0 = {theta0:g} rad", f"it was armed, and arming again was "
                          f"refused ({exc}): the pendulum is disarmed")
        return f"reset to θ0 = {theta0:g} rad and armed again (it was armed)"

    def _armed(self) -> bool:
        try:
            return self._link.status().armed
        except Exception:  # a status that cannot be read: the reset itself will say why
            return False

    def reset_to(self, where: str) -> str:
        """*Reset to hanging*: the simulated pendulum at rest straight down, disarmed (the
        balance controller would trip at once; Swing-up brings it up). *Reset to upright*:
        θ0 = 0 at rest, armed again if it was armed."""
        with self._lock:
            where = check.choice("reset to", where, ("hanging", "upright"))
            if where == "upright":
                return self._reset_keeping_arm(0.0)
            self._require_sim("reset to hanging")
            self._link.command("reset", HANGING)
            return ("reset to hanging (θ0 = π), disarmed: Swing-up brings it up "
                    "and balances it")

    def reset_tilt_bound(self) -> float:
        """The largest reset tilt |θ0| [rad] the Reset button takes in force now."""
        bound = self._link.tilt_limit
        if self._link.backend == "sim":
            bound = min(bound, self.envelope().tilt)
        return bound
