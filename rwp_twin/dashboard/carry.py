"""What a loop restart on new parameters keeps of the user's edits, and what it drops.

*Use for the twin* (the Identify folder) restarts the simulated loop on identified
parameters. A fresh loop starts from the defaults of its parameters; the user's edits
(Q, R, the estimator, the sensors, the swing-up, the limits) are carried over to it,
except where they no longer apply, and every one dropped is listed with the reason:

- a **wheel edit** (the Flywheel folder) is dropped: the identified b2 and the friction
  are the measured wheel's, and a drawn disk on top of them would be a different plant;
- **direct K** is kept only if it still stabilises the new plant at the loop's rate;
- a **current limit** or **tilt cut-off** looser than the new loop's supervisor is
  tightened to it (the supervisor's are fixed per loop).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

from rwp_twin import checks as check
from rwp_twin.errors import UserError
from rwp_twin.params import Params
from rwp_twin.runtime.tunables import Tunables

CARRIED = ("estimator", "estimator_options", "Q", "R", "K", "max_current", "tilt_limit",
           "sensor_bias", "noise_std", "pendulum_cpr", "wheel_cpr", "after_fall",
           "swing_gain", "swing_target", "catch_margin")
"""Tunables a restart carries over when the user changed them (start_mode is the loop's)."""
LABELS = {"estimator_options": "estimator options", "Q": "Q", "R": "R", "K": "direct K",
          "max_current": "current limit", "tilt_limit": "tilt cut-off",
          "sensor_bias": "bias δ", "noise_std": "noise σ", "pendulum_cpr": "pendulum encoder",
          "wheel_cpr": "wheel encoder", "after_fall": "after a fall",
          "swing_gain": "swing-up gain", "swing_target": "target energy η",
          "catch_margin": "catch margin", "flywheel": "wheel edit"}


@dataclass(frozen=True)
class Carried:
    """The tunables for the restarted loop, and what happened to each edit."""

    tunables: Tunables
    kept: tuple[str, ...]
    """Edits carried over, by label."""
    dropped: tuple[str, ...]
    """Edits dropped or changed, each with its reason."""

    def summary(self) -> str:
        """One line for the status and the Identify folder ('' when nothing was edited)."""
        parts = []
        if self.kept:
            parts.append("kept your " + ", ".join(self.kept))
        if self.dropped:
            parts.append("discarded: " + "; ".join(self.dropped))
        return "; ".join(parts)


def carry_over(edited: Tunables, old_defaults: Tunables, new_defaults: Tunables,
               new_params: Params, rate: float, max_current: float,
               tilt_limit: float) -> Carried:
    """``new_defaults`` with the edits of ``edited`` (what differs from ``old_defaults``)
    that still apply to ``new_params`` at ``rate`` [Hz] under the new supervisor's
    ``max_current`` [A] and ``tilt_limit`` [rad]."""
    changes: dict[str, object] = {}
    kept: list[str] = []
    dropped: list[str] = []
    names = {f.name for f in fields(Tunables)}
    for name in CARRIED:
        if name not in names or getattr(edited, name) == getattr(old_defaults, name):
            continue
        value = getattr(edited, name)
        label = LABELS.get(name, name)
        if name == "K" and value is not None:
            try:
                check.stable_gains("K direct", value, new_params.a1, new_params.b1,
                                   new_params.b2, rate)
            except UserError as exc:
                dropped.append(f"direct K (not stabilising on the new plant: {exc}); LQR "
                               "from your Q and R instead")
                continue
        if name == "max_current" and isinstance(value, float) and value > max_current:
            dropped.append(f"current limit {value:g} A tightened to the supervisor's "
                           f"{max_current:g} A")
            value = max_current
        if name == "tilt_limit" and isinstance(value, float) and value > tilt_limit:
            dropped.append(f"tilt cut-off {value:g} rad tightened to the supervisor's "
                           f"{tilt_limit:g} rad")
            value = tilt_limit
        changes[name] = value
        if name != "estimator_options" or "estimator" not in changes:
            kept.append(label)
    if edited.flywheel != old_defaults.flywheel and edited.flywheel:
        disk = dict(edited.flywheel)
        diameter = disk.get("diameter")
        shown = (f"D = {diameter:.4g} m" if isinstance(diameter, float)
                 and math.isfinite(diameter) else "the disk drawn")
        dropped.append(f"wheel edit ({shown}): the identified b2 and friction are the "
                       "measured wheel's")
    tunables = new_defaults
    if changes:
        try:
            tunables = new_defaults.replace(**changes)
        except Exception as exc:  # one edit the new defaults refuse: start clean, say so
            return Carried(new_defaults, (), (f"all edits ({exc})",))
    return Carried(tunables, tuple(kept), tuple(dropped))
