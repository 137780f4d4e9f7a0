"""The catching-region PNG of ``rwp-twin region --plot``: the map and the slab over it."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from rwp_twin.errors import UserError
from rwp_twin.region.map import RegionMap


def save_region_plot(result: RegionMap, path: str | Path) -> None:
    """Caught cells coloured by settling time, the others grey; the slab's two edges."""
    from matplotlib.figure import Figure  # no pyplot: no GUI backend, no global state

    fig = Figure(figsize=(7.0, 5.5), dpi=110)
    ax = fig.add_subplot()
    theta, rate = result.theta, result.theta_dot
    dx = (theta[-1] - theta[0]) / (len(theta) - 1) / 2
    dy = (rate[-1] - rate[0]) / (len(rate) - 1) / 2
    extent = (theta[0] - dx, theta[-1] + dx, rate[0] - dy, rate[-1] + dy)
    ax.imshow(np.where(result.caught, 0.0, 1.0), origin="lower", extent=extent, aspect="auto",
              cmap="Greys", vmin=0.0, vmax=2.5, interpolation="nearest")
    if result.probability is None:
        settle = np.ma.masked_invalid(result.settle_time)
        image = ax.imshow(settle, origin="lower", extent=extent, aspect="auto", cmap="viridis",
                          interpolation="nearest")
        fig.colorbar(image, ax=ax, label="settling time [s] (caught cells)")
    else:
        image = ax.imshow(result.probability, origin="lower", extent=extent, aspect="auto",
                          cmap="RdYlGn", vmin=0.0, vmax=1.0, interpolation="nearest")
        fig.colorbar(image, ax=ax, label=f"probability of catching ({result.plants} plants "
                                         "drawn)")
    fine = np.linspace(rate[0], rate[-1], 200)
    low, high = result.bound.theta_limits(fine, result.wheel_speed)
    ax.plot(low, fine, "r--", lw=1.2, label="catching slab (clamped current, linearised)")
    ax.plot(high, fine, "r--", lw=1.2)
    ax.set_xlim(extent[0], extent[1])
    ax.set_ylim(extent[2], extent[3])
    ax.set_xlabel("initial tilt θ0 [rad]")
    ax.set_ylabel("initial tilt rate θ̇0 [rad/s]")
    ax.set_title(f"catching region: {result.estimator} at {result.rate:g} Hz, "
                 f"wheel {result.wheel_speed:g} rad/s, {int(result.caught.sum())} caught")
    ax.legend(loc="upper right", fontsize=8)
    try:
        fig.savefig(path)
    except OSError as exc:
        raise UserError(f"{path}: cannot write: {exc.strerror}") from None
