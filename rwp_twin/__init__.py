"""rwp-twin: a digital twin of a reaction-wheel inverted pendulum.

Conventions (docs/design.md §1): SI units inside the code; θ is the pendulum angle
from upright; θ_r the rotor angle relative to the pendulum; τ the motor torque
on the rotor (the pendulum feels −τ); the linear-design state is X = (θ, θ̇, θ̇_r).
"""

from rwp_twin import _numba_cache

__version__ = "0.1.0"

_numba_cache.configure()
