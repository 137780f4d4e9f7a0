"""Slots of the controller block's parameter and state vectors, and the mode codes.

The compiled loop sees the controller as two flat float64 vectors
(:class:`rwp_twin.control.lqr.ControllerBlock`); these module-level integers name
their entries, and numba freezes them into the kernels. The first five
parameter slots are the LQR's (``ControllerConfig.as_array()``, what
:func:`rwp_twin.control.lqr.control_current` takes); the rest carry the mode
machine of :mod:`rwp_twin.control.modes`.
"""

from __future__ import annotations

from rwp_twin.control.swing_up import LAW_SIZE
from rwp_twin.plant.friction import LAW_SIZE as _FRICTION_LAW_SIZE

# --- parameter vector -----------------------------------------------------------
CP_K1, CP_K2, CP_K3 = 0, 1, 2
"""Gains on θ, θ̇, θ̇_r [A/rad, A·s/rad, A·s/rad]."""
CP_MAX_CURRENT = 3
"""The current clamp [A]."""
CP_TILT_LIMIT = 4
"""The tilt cut-off [rad]: beyond it the LQR gives 0 A and catch/balance count a fall."""
LQR_SIZE = 5
"""Length of the LQR part (``ControllerConfig.as_array()``)."""
CP_START_MODE = 5
"""MODE_* the controller starts in after a reset."""
CP_AFTER_FALL = 6
"""AFTER_FALL_*: what catch/balance do beyond the tilt cut-off."""
CP_LAW = 7
"""First of the swing-up law's LAW_SIZE slots (``SwingUpLaw.as_array``, E* from the model a1)."""
CP_A1 = CP_LAW + LAW_SIZE
"""Model a1 = ml·g/J [1/s²]."""
CP_B1 = CP_A1 + 1
"""Model b1 = −k/J [rad/(s²·A)]."""
CP_B2 = CP_A1 + 2
"""Model b2 = (J + J_r)·k/(J·J_r) [rad/(s²·A)]."""
CP_MAX_VOLTAGE = CP_A1 + 3
"""Drive supply U_max [V] (the back-EMF window of the swing-up)."""
CP_RESISTANCE = CP_A1 + 4
"""Winding resistance R [Ω]."""
CP_TORQUE_CONSTANT = CP_A1 + 5
"""Torque constant k [N·m/A]."""
CP_SLAB_ROW = CP_A1 + 6
"""First of three: w of the catching slab |w·X| < reach (``rwp_twin.control.catching_bound``)."""
CP_SLAB_REACH = CP_SLAB_ROW + 3
"""The slab's reach [rad] at the part of the clamp left to the pendulum (the clamp less
the wheel term's share, see CP_WHEEL_TERM_LIMIT)."""
CP_CATCH_ENTER = CP_SLAB_REACH + 1
"""Swing-up hands over to catch once |w·X| < this fraction of the reach."""
CP_CATCH_EXIT = CP_SLAB_REACH + 2
"""Catch goes back to swing-up once |w·X| > this fraction of the reach (≥ CP_CATCH_ENTER)."""
CP_SETTLE_BAND = CP_SLAB_REACH + 3
"""|θ| [rad] within which catch counts as settling."""
CP_SETTLE_TIME = CP_SLAB_REACH + 4
"""Time [s] within the settle band after which catch becomes balance."""
CP_WHEEL_TERM_LIMIT = CP_SETTLE_TIME + 1
"""Bound [A] on the LQR's wheel-speed term k3·θ̇_r in catch and balance (inf: none)."""
CP_COMPENSATION = CP_WHEEL_TERM_LIMIT + 1
"""Nonzero: friction compensation, the LQR's current (catch and balance) plus
f_r(θ̇_r̂)/k, the bearing's friction torque at the estimated wheel speed over the torque
constant, before the clamp (0: off, the plain LQR bit for bit)."""
CP_BEARING_LAW = CP_COMPENSATION + 1
"""First of the bearing's friction law block (``rwp_twin.plant.friction``, FRICTION_LAW_SIZE
slots, torques [N·m]): the model's law, the one the plant and the estimators run."""
FRICTION_LAW_SIZE = _FRICTION_LAW_SIZE
"""Length of the bearing's law block (``rwp_twin.plant.friction.LAW_SIZE``)."""
CONTROLLER_SIZE = CP_BEARING_LAW + FRICTION_LAW_SIZE
"""Length of a :class:`~rwp_twin.control.lqr.ControllerBlock`'s parameter vector."""

# --- state vector ---------------------------------------------------------------
CS_COMMAND = 0
"""The command of the last sample the controller stepped on [A]."""
CS_MODE = 1
"""The mode (MODE_*)."""
CS_TIME_IN_MODE = 2
"""Measured time since the mode was entered [s]."""
CS_TIME = 3
"""Measured time since the reset [s] (the sum of the samples' intervals)."""
CS_BALANCE_START = 4
"""CS_TIME when balance was last entered [s]; NaN while it has not been."""
CS_SETTLED_FOR = 5
"""Time [s] catch has kept |θ| within the settle band without a break."""
CS_FALLS = 6
"""Falls (catch/balance beyond the tilt cut-off) since the reset."""
CS_ENERGY_HELD = 7
"""Swing-up: the energy E − E* [rad²/s²] judged at the last turning point or upright
crossing (NaN: judge at the next sample)."""
CS_PREVIOUS_RATE = 8
"""Swing-up: θ̇ of the previous sample [rad/s] (turning points)."""
CS_PREVIOUS_THETA = 9
"""Swing-up: wrapped θ of the previous sample [rad] (upright crossings)."""
CONTROLLER_STATE_SIZE = 10
"""Length of a :class:`~rwp_twin.control.lqr.ControllerBlock`'s state vector."""

# --- codes ----------------------------------------------------------------------
MODE_IDLE, MODE_SWING_UP, MODE_CATCH, MODE_BALANCE = 0, 1, 2, 3
MODE_NAMES = ("idle", "swing-up", "catch", "balance")
"""MODE_* → name (``--mode``, telemetry, status)."""
AFTER_FALL_STAY, AFTER_FALL_SWING_UP, AFTER_FALL_DISARM = 0, 1, 2
AFTER_FALL_NAMES = ("stay", "swing-up", "disarm")
"""AFTER_FALL_* → name: ``stay`` keeps the mode (0 A beyond the cut-off, the LQR again
inside: the static controller), ``swing-up`` pumps again, ``disarm`` goes idle."""
