"""What one export holds, checked before anything is written, and where it came from.

An :class:`ExportSpec` is the whole configuration of the loop step that goes into the C:
the estimator's packed parameters (``params_array()``), the controller's block parameters
(``ControllerConfig.block_params()``), the supervisor's limits and the loop's gap rule.
The C reads exactly these numbers, so the Python step built from the same spec
(:mod:`rwp_twin.export.reference`) is what the C must reproduce.
"""

from __future__ import annotations

import datetime as _dt
import hashlib
import json
import math
import shlex
import sys
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from rwp_twin import __version__, checks
from rwp_twin.control.lqr import ControllerConfig
from rwp_twin.control.swing_up import SwingUpLaw
from rwp_twin.errors import UserError
from rwp_twin.estimators import ESTIMATOR_NAMES, KIND_TRUE, make_estimator
from rwp_twin.estimators.estimator import Estimator
from rwp_twin.params import Params
from rwp_twin.runtime.config import LoopConfig
from rwp_twin.runtime.supervisor import SafetyLimits

REALS = ("double", "float")
"""``--real``: the C type of every quantity but time."""
MODES = ("balance", "swing-up")
"""``--mode``: where the exported controller starts."""
EXPORTABLE_ESTIMATORS = tuple(name for name, kind in ESTIMATOR_NAMES.items() if kind != KIND_TRUE)
"""Every estimator kind but ``true`` (it reads the simulated plant's exact velocities,
which no firmware has)."""


@dataclass(frozen=True)
class ExportSpec:
    """One export: the loop step's numbers and its provenance."""

    params: Params
    estimator_name: str
    estimator: Estimator
    controller: ControllerConfig
    limits: SafetyLimits
    rate: float
    """Loop rate [Hz]: the LQR's design period and the gap rule's period."""
    real: str = "double"
    max_missed_periods: int = LoopConfig.max_missed_periods
    """Periods without a reading after which the loop trips and starts the estimator afresh."""
    params_source: str = ""
    """Where the parameters came from (a file, a preset, a rig)."""
    params_digest: str = ""
    """sha256 of the parameter file's bytes (of the canonical JSON for a preset)."""
    command: str = field(default_factory=lambda: shlex.join(["rwp-twin", *sys.argv[1:]]))
    created: str = field(
        default_factory=lambda: _dt.datetime.now(_dt.UTC).strftime("%Y-%m-%d %H:%M:%S UTC")
    )
    version: str = __version__

    @property
    def period(self) -> float:
        """Nominal sample period [s]."""
        return 1.0 / self.rate

    @property
    def kind(self) -> int:
        """The estimator's KIND_*."""
        return int(self.estimator.kind)

    @property
    def est_params(self) -> np.ndarray:
        """The estimator's packed parameters (P_* slots)."""
        return np.ascontiguousarray(self.estimator.params_array(), dtype=np.float64)

    @property
    def ctrl_params(self) -> np.ndarray:
        """The controller's block parameters (CP_* slots)."""
        return np.ascontiguousarray(self.controller.block_params(), dtype=np.float64)

    @property
    def mode(self) -> str:
        """The controller's start mode."""
        return self.controller.start_mode

    def with_real(self, real: str) -> ExportSpec:
        """The same export in another real type."""
        from dataclasses import replace

        return replace(self, real=check_real(real))


def check_real(real: str) -> str:
    """``real`` if it is ``double`` or ``float``; else a UserError."""
    if real not in REALS:
        raise UserError(f"--real: expected one of {', '.join(REALS)}, got {real!r}")
    return real


def check_estimator(name: str) -> str:
    """``name`` if the firmware can run it; else a one-line UserError."""
    if name == "true":
        raise UserError(
            "--estimator true: it reads the simulated plant's exact velocities, which no "
            f"firmware has (choose one of {', '.join(EXPORTABLE_ESTIMATORS)})"
        )
    if name not in EXPORTABLE_ESTIMATORS:
        raise UserError(
            f"--estimator: unknown estimator {name!r} (expected one of "
            f"{', '.join(EXPORTABLE_ESTIMATORS)})"
        )
    return name


def params_digest(params: Params, source: Path | None) -> str:
    """sha256 of the parameter file's bytes, or of ``params``' canonical JSON without one."""
    if source is not None:
        return hashlib.sha256(source.read_bytes()).hexdigest()
    text = json.dumps(params.to_dict(), sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()


def build_spec(
    params: Params,
    *,
    estimator: str = "homd-bias",
    rate: float = 1000.0,
    mode: str = "balance",
    real: str = "double",
    gains: tuple[float, float, float] | None = None,
    after_fall: str | None = None,
    swing_gain: float | None = None,
    stale_limit: float = 0.02,
    wheel_speed_limit: float = 500.0,
    params_source: str = "",
    params_file: Path | None = None,
    friction_compensation: bool = False,
) -> ExportSpec:
    """The export of ``params``' loop at ``rate`` [Hz]; every bad value is a UserError.

    The estimators carry ``params``' friction laws in their known model part, as the twin's
    do; ``friction_compensation`` adds the bearing's friction current to the LQR's
    (``ControllerConfig.friction_compensation``).

    ``gains`` (K on θ, θ̇, θ̇_r) replace the LQR design and must be stable at ``rate``
    under zero-order hold; without them the LQR is designed for the period 1/rate.
    ``mode``: ``balance`` (the static LQR, stay after a fall) or ``swing-up`` (pump from
    hanging, pump again after a fall); ``after_fall`` overrides that policy.
    """
    check_estimator(estimator)
    check_real(real)
    if mode not in MODES:
        raise UserError(f"--mode: expected one of {', '.join(MODES)}, got {mode!r}")
    with checks.as_error(UserError):
        checks.in_range("--rate", rate, 10.0, 100_000.0, "Hz")
    period = 1.0 / rate
    limits = SafetyLimits.for_params(
        params, stale_limit=stale_limit, wheel_speed_limit=wheel_speed_limit
    )
    if after_fall is None:
        after_fall = "swing-up" if mode == "swing-up" else "stay"
    law = None if swing_gain is None else SwingUpLaw(gain=swing_gain)
    if gains is None:
        controller = ControllerConfig.from_params(
            params, dt=period, tilt_limit=limits.tilt_limit, start_mode=mode,
            after_fall=after_fall, swing_up=law, friction_compensation=friction_compensation,
        )
    else:
        with checks.as_error(UserError):
            stable = checks.stable_gains(
                "--gains", gains, params.a1, params.b1, params.b2, rate
            )
        controller = ControllerConfig.from_params(
            params, K=np.array(stable), tilt_limit=limits.tilt_limit, start_mode=mode,
            after_fall=after_fall, swing_up=law, friction_compensation=friction_compensation,
        )
    if controller.max_current > limits.max_current or not math.isfinite(controller.max_current):
        raise UserError(
            f"controller clamp {controller.max_current:g} A exceeds the supervisor's "
            f"{limits.max_current:g} A"
        )
    estimator_object = make_estimator(estimator, params, period)
    return ExportSpec(
        params=params,
        estimator_name=estimator,
        estimator=estimator_object,
        controller=controller,
        limits=limits,
        rate=float(rate),
        real=real,
        params_source=params_source,
        params_digest=params_digest(params, params_file),
    )
