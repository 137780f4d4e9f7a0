"""Tunables: what clients may change while the loop runs, as one frozen, validated snapshot.

A change goes through two stages so that nothing slow ever runs in the loop:

1. :func:`prepare` (in the client, or before the loop starts) validates the
   values, designs the LQR gains and builds the estimator. These checks take
   milliseconds (Riccati equations, eigenvalues), more than a 1 kHz tick has.
2. The result travels as plain data (:meth:`PreparedTunables.to_wire`); the
   loop checks it cheaply with :func:`from_wire` (types, ranges, array sizes,
   microseconds) and swaps the whole snapshot in at the next tick.

An estimator needs only its kind and its flat parameter array in the loop
(:class:`PackedEstimator`); the controller only K and its two limits.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from rwp_twin import checks
from rwp_twin.control.layout import AFTER_FALL_NAMES, MODE_NAMES
from rwp_twin.control.lqr import (
    DEFAULT_Q,
    DEFAULT_R,
    ControllerConfig,
    ControllerModel,
    design_lqr,
    zoh_current,
)
from rwp_twin.control.modes import deadbeat_gain
from rwp_twin.control.pendulum_sensor import PENDULUM_SENSORS
from rwp_twin.control.swing_up import SwingUpLaw
from rwp_twin.errors import UserError
from rwp_twin.estimators import ESTIMATOR_NAMES, PARAM_SIZE, estimator_options, make_estimator
from rwp_twin.estimators.layout import P_A1, P_B1, P_B2
from rwp_twin.params import MAX_CPR, MAX_CURRENT, Flywheel, ParameterError, Params

FLYWHEEL_KEYS = tuple(f.name for f in dataclasses.fields(Flywheel))
SIMULATION_FIELDS = ("sensor_bias", "noise_std", "pendulum_cpr", "wheel_cpr")
"""Tunables that only a simulated plant can honour."""
MAX_TILT_LIMIT = 1.0
"""Largest controller tilt cut-off accepted [rad]: beyond it the linear design is meaningless."""
MIN_TILT_LIMIT = 1e-3
"""Smallest controller tilt cut-off accepted [rad] (one encoder count of a 6283-count encoder)."""
MIN_CURRENT_LIMIT = 1e-3
"""Smallest controller current clamp accepted [A]."""
MAX_WEIGHT = 1e6
"""Largest LQR weight accepted (Q entries, R)."""
MIN_R = 1e-6
"""Smallest LQR current weight R accepted [1/A²]: below it the design asks for gains beyond
:data:`~rwp_twin.checks.MAX_GAIN`."""
MAX_SWING_GAIN = 10.0
"""Largest swing-up energy gain accepted [A·s³/rad³] (the default is 0.05)."""
MAX_TARGET_FACTOR = 2.0
"""Largest swing-up target energy factor accepted (1 aims at upright)."""
MAX_ESTIMATOR_PARAM = 1e9
"""Largest magnitude of any entry of a prepared estimator's parameter array (gains, model
constants, sub-steps): the loop refuses a snapshot beyond it whoever prepared it."""


class TunablesError(UserError):
    """A tunables snapshot was rejected; the message names the field and the reason."""


def _number(name: str, value: Any, *, low: float = -math.inf, positive: bool = False,
            high: float = math.inf) -> float:
    where = f"tunable {name}"
    try:
        if positive:
            return checks.positive(where, value, high)
        if low == 0.0:
            return checks.non_negative(where, value, high)
        return checks.in_range(where, value, low, high)
    except checks.InvalidValue as exc:
        raise TunablesError(str(exc)) from None


def _vector(name: str, value: Any, size: int, bound: float = math.inf) -> tuple[float, ...]:
    with checks.as_error(TunablesError):
        return checks.vector(f"tunable {name}", value, size, bound)


def _counts(name: str, value: Any) -> int:
    """An encoder resolution: a whole number of counts per revolution in [0, MAX_CPR]."""
    with checks.as_error(TunablesError):
        return checks.whole_number(f"tunable {name}", value, 0, MAX_CPR)


def _option_value(name: str, value: Any) -> Any:
    """An estimator option as an immutable JSON-able value (numbers, strings, lists of numbers),
    each number bounded by MAX_GAIN (an estimator's own checks then apply)."""
    if isinstance(value, str):
        return value
    bound = checks.MAX_GAIN
    if isinstance(value, list | tuple):
        return tuple(_number(f"{name}[{i}]", v, low=-bound, high=bound)
                     for i, v in enumerate(value))
    return _number(name, value, low=-bound, high=bound)


@dataclass(frozen=True)
class Tunables:
    """Everything a client may change at run time (SI units)."""

    estimator: str = "homd-bias"
    """Estimator name, one of ``rwp_twin.estimators.ESTIMATOR_NAMES``."""
    estimator_options: tuple[tuple[str, Any], ...] = ()
    """Keyword options of that estimator (gains, alpha, …) as sorted (name, value) pairs."""
    Q: tuple[float, float, float] = tuple(np.diag(DEFAULT_Q).tolist())
    """LQR diagonal weights on (θ, θ̇, θ̇_r)."""
    R: float = DEFAULT_R
    """LQR weight on the current [1/A²]."""
    K: tuple[float, float, float] | None = None
    """Direct state-feedback gains; None designs them by LQR from Q and R."""
    max_current: float = 5.0
    """The controller's current clamp [A] (the supervisor's hardware clamp still applies)."""
    tilt_limit: float = 0.3
    """|θ̂| beyond which the controller commands zero [rad]."""
    sensor_bias: float = 0.0
    """Simulated pendulum encoder bias δ [rad]."""
    noise_std: float = 0.0
    """Simulated encoder noise σ [rad]."""
    pendulum_cpr: int = 0
    """Simulated pendulum encoder resolution [counts/rev]; 0 = ideal (no rounding)."""
    wheel_cpr: int = 0
    """Simulated motor encoder resolution [counts/rev]; 0 = ideal."""
    flywheel: tuple[tuple[str, float | None], ...] = ()
    """Overrides of the flywheel's parameters (``[flywheel]`` keys of a parameter file)."""
    start_mode: str = "balance"
    """Controller mode after a reset: idle, swing-up, catch or balance."""
    after_fall: str = "stay"
    """What catch/balance do beyond the tilt cut-off: stay, swing-up or disarm."""
    swing_gain: float | None = None
    """Swing-up energy gain G [A·s³/rad³]; None: the model's deadbeat gain."""
    swing_target: float = SwingUpLaw.target_factor
    """Swing-up target energy factor η (E* = (η − 1)·2·a1; 1 aims at upright)."""
    catch_margin: float = 0.3
    """Fraction of the catching slab kept as margin when swing-up hands over to catch."""
    pendulum_sensor: str = "encoder"
    """What the estimator's pendulum angle comes from: "encoder", or "accelerometers" (the
    backend's boards through the model-based observer; docs/accelerometers.md)."""
    friction_compensation: bool = False
    """Add the bearing's friction torque at the estimated wheel speed, over k, to the LQR's
    current (``ControllerConfig.friction_compensation``); off: the plain LQR."""

    def __post_init__(self) -> None:
        if self.estimator not in ESTIMATOR_NAMES:
            raise TunablesError(
                f"tunable estimator: unknown {self.estimator!r} "
                f"(expected one of {', '.join(ESTIMATOR_NAMES)})"
            )
        options = dict(self.estimator_options)
        allowed = estimator_options(self.estimator)
        for key in options:
            if key not in allowed:
                raise TunablesError(
                    f"tunable estimator_options: {self.estimator!r} has no option {key!r} "
                    f"(expected one of {', '.join(allowed) or 'none'})"
                )
        normal = tuple(sorted((k, _option_value(k, v)) for k, v in options.items()))
        object.__setattr__(self, "estimator_options", normal)
        q = _vector("Q", self.Q, 3, MAX_WEIGHT)
        for i, weight in enumerate(q):
            _number(f"Q[{i}]", weight, low=0.0)
        object.__setattr__(self, "Q", q)
        with checks.as_error(TunablesError):
            r = checks.in_range("tunable R", checks.positive("tunable R", self.R), MIN_R,
                                MAX_WEIGHT)
        object.__setattr__(self, "R", r)
        if self.K is not None:
            object.__setattr__(self, "K", _vector("K", self.K, 3, checks.MAX_GAIN))
        current = _number("max_current", self.max_current, low=MIN_CURRENT_LIMIT,
                          high=MAX_CURRENT)
        object.__setattr__(self, "max_current", current)
        tilt = _number("tilt_limit", self.tilt_limit, low=MIN_TILT_LIMIT, high=MAX_TILT_LIMIT)
        object.__setattr__(self, "tilt_limit", tilt)
        bias = _number("sensor_bias", self.sensor_bias, low=-math.pi, high=math.pi)
        object.__setattr__(self, "sensor_bias", bias)
        object.__setattr__(self, "noise_std", _number("noise_std", self.noise_std, low=0.0,
                                                      high=1.0))
        object.__setattr__(self, "pendulum_cpr", _counts("pendulum_cpr", self.pendulum_cpr))
        object.__setattr__(self, "wheel_cpr", _counts("wheel_cpr", self.wheel_cpr))
        object.__setattr__(self, "flywheel", _flywheel_overrides(self.flywheel))
        for name, names in (("start_mode", MODE_NAMES), ("after_fall", AFTER_FALL_NAMES),
                            ("pendulum_sensor", PENDULUM_SENSORS)):
            if getattr(self, name) not in names:
                raise TunablesError(
                    f"tunable {name}: unknown {getattr(self, name)!r} "
                    f"(expected one of {', '.join(names)})"
                )
        if self.swing_gain is not None:
            gain = _number("swing_gain", self.swing_gain, low=0.0, high=MAX_SWING_GAIN)
            object.__setattr__(self, "swing_gain", gain)
        object.__setattr__(self, "swing_target", _number("swing_target", self.swing_target,
                                                         low=0.0, high=MAX_TARGET_FACTOR))
        object.__setattr__(self, "catch_margin", _number("catch_margin", self.catch_margin,
                                                         low=0.0, high=0.95))
        if not isinstance(self.friction_compensation, bool):
            raise TunablesError("tunable friction_compensation: expected true or false, got "
                                f"{self.friction_compensation!r}")

    @classmethod
    def defaults(cls, params: Params, **changes: Any) -> Tunables:
        """The defaults for ``params`` (its current limit and sensor settings), then ``changes``."""
        sensors = params.sensors
        base = cls(
            max_current=params.motor.max_current,
            sensor_bias=sensors.pendulum_bias,
            noise_std=sensors.noise_std,
            pendulum_cpr=sensors.pendulum_cpr,
            wheel_cpr=sensors.wheel_cpr,
        )
        return base.replace(**changes)

    def replace(self, **changes: Any) -> Tunables:
        """A validated copy with ``changes``; ``estimator_options``/``flywheel`` may be dicts."""
        changes = _known(changes)
        if "estimator" in changes and "estimator_options" not in changes:
            if changes["estimator"] != self.estimator:
                changes["estimator_options"] = ()
        return dataclasses.replace(self, **changes)

    def to_dict(self) -> dict[str, Any]:
        """Plain JSON-able data; :meth:`from_dict` reads it back."""
        data = dataclasses.asdict(self)
        data["estimator_options"] = {
            k: list(v) if isinstance(v, tuple) else v for k, v in self.estimator_options
        }
        data["flywheel"] = dict(self.flywheel)
        data["Q"] = list(self.Q)
        data["K"] = None if self.K is None else list(self.K)
        return data

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> Tunables:
        """Validated tunables from :meth:`to_dict` data; unknown keys are rejected."""
        if not isinstance(data, Mapping):
            raise TunablesError(f"tunables must be an object, got {data!r}")
        # One validation, not two: cls().replace(...) would check the defaults first.
        return cls(**_known(dict(data)))


_FIELDS = frozenset(f.name for f in dataclasses.fields(Tunables))


def _known(changes: dict[str, Any]) -> dict[str, Any]:
    """``changes`` of tunables with mappings as the pairs the fields hold; an unknown name is
    a TunablesError."""
    unknown = sorted(set(changes) - _FIELDS)
    if unknown:
        raise TunablesError(f"unknown tunable {unknown[0]!r}")
    for key in ("estimator_options", "flywheel"):
        if isinstance(changes.get(key), Mapping):
            changes[key] = tuple(changes[key].items())
    return changes


def _flywheel_overrides(value: Any) -> tuple[tuple[str, float | None], ...]:
    pairs = dict(value.items() if isinstance(value, Mapping) else value)
    out = []
    for key, v in sorted(pairs.items()):
        if key not in FLYWHEEL_KEYS:
            expected = ", ".join(FLYWHEEL_KEYS)
            raise TunablesError(f"tunable flywheel: unknown key {key!r} (expected {expected})")
        out.append((key, None if v is None else _number(f"flywheel.{key}", v)))  # bounds: Params
    return tuple(out)


def model_params(base: Params, tunables: Tunables) -> Params:
    """``base`` with the tunables' flywheel overrides, validated like a parameter file.

    Also rejects a controller clamp above what the motor can take.
    """
    if tunables.max_current > base.motor.max_current:
        raise TunablesError(
            f"tunable max_current: {tunables.max_current:g} A exceeds the motor's "
            f"{base.motor.max_current:g} A"
        )
    if not tunables.flywheel:
        return base
    try:
        return base.with_flywheel(**dict(tunables.flywheel))
    except ParameterError as exc:
        reason = str(exc).removeprefix("<parameters>: ")
        raise TunablesError(f"tunable flywheel: {reason}") from None


@dataclass(frozen=True)
class PackedEstimator:
    """An estimator as the loop runs it: its kind and flat parameter array."""

    name: str
    kind: int
    values: tuple[float, ...]

    def params_array(self) -> np.ndarray:
        """The parameter vector for the compiled kernels."""
        return np.array(self.values, dtype=np.float64)


@dataclass(frozen=True)
class PreparedTunables:
    """A snapshot ready for the loop: the tunables and what was built from them."""

    tunables: Tunables
    params: Params
    """The model parameters (flywheel overrides applied)."""
    estimator: PackedEstimator
    controller: ControllerConfig

    def gains(self) -> dict[str, Any]:
        """The state feedback that runs: ``K`` [A/rad, A·s/rad, A·s/rad] and its ``source``,
        "lqr" (designed from the tunables' Q and R) or "user" (the tunables' own K)."""
        source = "lqr" if self.tunables.K is None else "user"
        return {"K": [float(k) for k in self.controller.K], "source": source}

    def to_wire(self) -> dict[str, Any]:
        """Plain data for the command channel."""
        return {
            "tunables": self.tunables.to_dict(),
            "estimator_kind": self.estimator.kind,
            "estimator_params": list(self.estimator.values),
            "K": list(self.controller.K),
        }


def prepare(tunables: Tunables, base: Params, dt: float) -> PreparedTunables:
    """Validate ``tunables`` fully and build the estimator and controller (milliseconds).

    Raises :class:`TunablesError` with the reason; runs outside the loop.
    """
    params = model_params(base, tunables)
    try:
        estimator = make_estimator(
            tunables.estimator, params, dt, **dict(tunables.estimator_options)
        )
        gains = design_lqr(params, tunables.Q, tunables.R, dt) if tunables.K is None else tunables.K
    except (UserError, TypeError, ValueError) as exc:
        raise TunablesError(f"tunables: {exc}") from None
    gains = stable_gains(params, gains, dt)
    packed = PackedEstimator(
        tunables.estimator, int(estimator.kind), tuple(estimator.params_array().tolist())
    )
    controller = controller_config(tunables, params, gains)
    return PreparedTunables(tunables, params, packed, controller)


def controller_config(
    tunables: Tunables, params: Params, gains: tuple[float, float, float]
) -> ControllerConfig:
    """The controller of ``tunables`` with gains K, its modes built on ``params``' model."""
    try:
        model = ControllerModel.from_params(params)
        gain = tunables.swing_gain
        if gain is None:
            gain = deadbeat_gain(model.a1, model.b1)
        law = SwingUpLaw(gain=gain, target_factor=tunables.swing_target)
        return ControllerConfig(
            K=gains,
            max_current=tunables.max_current,
            tilt_limit=tunables.tilt_limit,
            start_mode=tunables.start_mode,
            after_fall=tunables.after_fall,
            swing_up=law,
            catch_margin=tunables.catch_margin,
            model=model,
            friction_compensation=tunables.friction_compensation,
        )
    except (UserError, ValueError) as exc:
        raise TunablesError(f"tunables: {exc}") from None


def stable_gains(params: Params, gains: Any, dt: float) -> tuple[float, float, float]:
    """K checked for the loop that runs it: bounded and stable at the sample time ``dt`` [s]."""
    with checks.as_error(TunablesError):
        return checks.stable_gains("tunable K", gains, params.a1, params.b1, params.b2, 1.0 / dt)


LQR_TOLERANCE = 1e-4
"""Largest deviation, relative to max |K|, of a K from the LQR optimality condition that
still counts as the LQR design of Q and R. A design of the project deviates by ≤ 3e-6 over
weights 1e-6…1e6 and rates 100–2000 Hz; 1.05 × the design by ≈ 0.05."""


def lqr_deviation(
    params: Params, q: tuple[float, float, float], r: float, gains: tuple[float, float, float],
    dt: float,
) -> float:
    """How far a stable ``gains`` is from being the discrete LQR of diag(``q``), ``r`` at the
    sample time ``dt`` [s] under zero-order hold: max |K* − K| / max |K|, where K* is the
    gain that is optimal for the cost-to-go P of K itself (P = Q + KᵀRK + AclᵀP·Acl, a 9×9
    linear solve, well under a millisecond, no Riccati iteration). K* = K exactly when K is
    the LQR gain (policy iteration's fixed point); a K not optimal moves."""
    phi, gamma = zoh_current(params, dt)  # the design's own model, friction kept
    k = np.asarray(gains, dtype=float)
    closed = phi - np.outer(gamma, k)
    cost = np.diag(q) + r * np.outer(k, k)
    at = closed.T
    # kron(Aᵀ, Aᵀ) written out: np.kron's generic path costs more than the solve.
    lyapunov = np.eye(9) - (at[:, None, :, None] * at[None, :, None, :]).reshape(9, 9)
    try:
        p = np.linalg.solve(lyapunov, cost.reshape(-1)).reshape(3, 3)
    except np.linalg.LinAlgError:
        return math.inf
    p = 0.5 * (p + p.T)
    optimal = (gamma @ p @ phi) / (r + gamma @ p @ gamma)
    scale = float(np.max(np.abs(k)))
    if not (math.isfinite(scale) and scale > 0.0):
        return math.inf
    return float(np.max(np.abs(optimal - k)) / scale)


def _estimator_values(data: Any, params: Params) -> tuple[float, ...]:
    """A client's estimator array: bounded, and built on the loop's own model constants."""
    values = _vector("estimator_params", data, PARAM_SIZE, MAX_ESTIMATOR_PARAM)
    for slot, name, expected in ((P_A1, "a1", params.a1), (P_B1, "b1", params.b1),
                                 (P_B2, "b2", params.b2)):
        if not math.isclose(values[slot], expected, rel_tol=1e-9, abs_tol=1e-12):
            raise TunablesError(
                f"tunable estimator_params[{slot}]: {name} = {values[slot]:.6g} is not the "
                f"loop's {expected:.6g} (prepare the snapshot for this loop's parameters)"
            )
    return values


def from_wire(data: Any, base: Params, dt: float) -> PreparedTunables:
    """The loop's check of a prepared snapshot (well under a millisecond); TunablesError on
    anything wrong. Nothing the client computed is trusted: arrays are bounded, the estimator
    must use the loop's model, and K must be stable at the loop's sample time ``dt`` [s]."""
    if not isinstance(data, Mapping):
        raise TunablesError(f"a prepared snapshot must be an object, got {data!r}")
    missing = [k for k in ("tunables", "estimator_kind", "estimator_params", "K") if k not in data]
    if missing:
        raise TunablesError(
            f"prepared snapshot lacks {missing[0]!r} (build it with runtime.tunables.prepare)"
        )
    tunables = Tunables.from_dict(data["tunables"])
    params = model_params(base, tunables)
    kind = data["estimator_kind"]
    if kind != ESTIMATOR_NAMES[tunables.estimator]:
        raise TunablesError(
            f"prepared snapshot: estimator kind {kind!r} is not that of {tunables.estimator!r}"
        )
    values = _estimator_values(data["estimator_params"], params)
    gains = stable_gains(params, data["K"], dt)
    if tunables.K is not None and gains != tunables.K:
        raise TunablesError(f"prepared snapshot: K {list(gains)} differs from tunable K")
    if tunables.K is None:
        # K None says "the LQR of Q and R": hold the client to it, or status would show a
        # design that is not the one running (probe C2).
        deviation = lqr_deviation(params, tunables.Q, tunables.R, gains, dt)
        if not deviation <= LQR_TOLERANCE:
            raise TunablesError(
                f"prepared snapshot: K ({', '.join(checks.fmt(k) for k in gains)}) is not the "
                f"LQR design of Q, R at this loop's rate (off by {deviation:.3g} of |K|); a K "
                "of your own goes in tunable K"
            )
    controller = controller_config(tunables, params, gains)
    packed = PackedEstimator(tunables.estimator, kind, values)
    return PreparedTunables(tunables, params, packed, controller)


def beyond_limits(
    tunables: Tunables, max_current: float, tilt_limit: float
) -> dict[str, tuple[float, float]]:
    """The controller limits of ``tunables`` looser than the supervisor's ``max_current`` [A]
    and ``tilt_limit`` [rad]: name → (value, bound); empty when both are within."""
    bounds = {"max_current": max_current, "tilt_limit": tilt_limit}
    return {k: (getattr(tunables, k), b) for k, b in bounds.items() if getattr(tunables, k) > b}


def tightened_to(
    prepared: PreparedTunables, max_current: float, tilt_limit: float
) -> PreparedTunables:
    """``prepared`` with the controller's clamp and cut-off at most ``max_current`` [A] and
    ``tilt_limit`` [rad]; K stays (the LQR design does not depend on either)."""
    tunables = prepared.tunables.replace(
        max_current=min(prepared.tunables.max_current, max_current),
        tilt_limit=min(prepared.tunables.tilt_limit, tilt_limit),
    )
    controller = dataclasses.replace(
        prepared.controller, max_current=tunables.max_current, tilt_limit=tunables.tilt_limit
    )
    return dataclasses.replace(prepared, tunables=tunables, controller=controller)
