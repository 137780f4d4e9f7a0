"""Diagnostics of a fit a control engineer expects: whiteness of the residuals, the friction law.

**Whiteness** (per log and output: θ of a free swing, the wheel angle of every log).
The residual e = measured − simulated (open loop from the first sample with the
measured current, as the fit) on the log's samples, its mean removed, gives

- the autocorrelation ρ_e(k) = Σ e_t·e_{t+k} / Σ e_t², k = 0 … L;
- the cross-correlation with the input u (the measured current, mean removed)
  ρ_eu(k) = Σ e_{t+k}·u_t / √(Σ e²·Σ u²), k = −L … L (k > 0: the residual after
  the input; a model that misses a dynamic of the input shows there).

If e is white and independent of u, √N·ρ_e(k) (k ≥ 1) and √N·ρ_eu(k) are
asymptotically standard normal (Ljung, *System Identification*, §16.6), so
±z/√N with z = 1.96 is the 95 % band of each. The portmanteau statistic
Q = N·Σ_{k=1..L} ρ_e(k)² is then χ² with L degrees of freedom (Box–Pierce), and
Q_eu = N·Σ_{k=−L..L} ρ_eu(k)² is χ² with 2L + 1: a test passes when its Q is below
the χ² 95 % quantile. Output-error residuals of a simulation over seconds are
not white on real logs (the misfit is a slow drift): the test says by how much.

**Friction**: the torque each joint's friction takes at speed ω, from the model
itself (its accelerations, so whatever friction law the fit used): the bearing's
is the torque k·I that holds the clamped wheel at ω, the pivot's J times the
deceleration of the free pendulum at ω, upright, wheel at rest, no current. The
clamped runs give points on the bearing's curve: over the last
:data:`STEADY_WINDOW` of each run, the wheel speed ω and acceleration ω̇ (of a
quadratic fit of the wheel angle, at the window's middle) and the torque
k·(I − ω̇/(b1 + b2)), the
current that holds it less the part that still accelerates the rotor (b1 + b2 =
k/J_r): at a steady state ω̇ = 0 and it is k·I.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np
from scipy.stats import chi2

from rwp_twin.identify import model
from rwp_twin.identify.fit import Prepared
from rwp_twin.identify.logs import Log

CONFIDENCE = 0.95
"""Level of the bands and the portmanteau tests."""
Z = 1.959963984540054
"""Two-sided standard normal quantile of :data:`CONFIDENCE`."""
MAX_LAGS = 50
"""Most lags of the correlations (L); fewer on a short log (a quarter of its samples)."""
LAG_STEP = 0.01
"""Spacing of the lags [s]: the residual and the input are taken on this grid (linear
interpolation; both are slow beside it). On the logs' own steps (0.35–2 ms) fifty lags
span 17–100 ms, where any residual of a simulation is correlated by construction; on
10 ms they span 0.5 s, half the chirps' swing period."""
STEADY_WINDOW = 2.0
"""Final stretch of a clamped run whose speed and torque make its friction point [s]."""


def _correlations(e: np.ndarray, u: np.ndarray, lags: int) -> dict[str, Any]:
    e = e - e.mean()
    u = u - u.mean()
    n = e.size
    energy = float(e @ e)
    scale_u = math.sqrt(energy * float(u @ u))
    auto = np.array([float(e[: n - k] @ e[k:]) for k in range(lags + 1)])
    auto = auto / energy if energy > 0 else np.zeros_like(auto)
    cross = np.array([float(e[k:] @ u[: n - k]) if k >= 0 else float(e[: n + k] @ u[-k:])
                      for k in range(-lags, lags + 1)])
    cross = cross / scale_u if scale_u > 0 else np.zeros_like(cross)
    q_auto = n * float(np.sum(auto[1:] ** 2))
    q_cross = n * float(np.sum(cross**2))
    limit_auto = float(chi2.ppf(CONFIDENCE, lags))
    limit_cross = float(chi2.ppf(CONFIDENCE, 2 * lags + 1))
    band = Z / math.sqrt(n)
    return {
        "autocorrelation": auto.tolist(),
        "cross_correlation": cross.tolist(),
        "band": band,
        "outside_auto": float(np.mean(np.abs(auto[1:]) > band)),
        "outside_cross": float(np.mean(np.abs(cross) > band)),
        "q_auto": q_auto, "q_auto_limit": limit_auto, "white": q_auto <= limit_auto,
        "q_cross": q_cross, "q_cross_limit": limit_cross,
        "independent": q_cross <= limit_cross,
    }


def whiteness(log: Log, p: np.ndarray, lags: int = MAX_LAGS) -> dict[str, Any]:
    """The whiteness tests of ``log``'s residuals with constants ``p`` (see the module), on
    a grid of :data:`LAG_STEP` (or the log's median step when coarser): file, kind,
    samples (of the grid), lags, lag_seconds (the grid's step) and per output (``theta``
    for a free swing, ``wheel``) the correlations, band and tests."""
    x = Prepared.of(log).simulate(p)
    period = max(LAG_STEP, float(np.median(np.diff(log.t))))
    grid = np.arange(log.t[0], log.t[-1], period)
    n = len(grid)
    lags = max(1, min(lags, n // 4))
    out: dict[str, Any] = {"file": log.file, "kind": log.kind, "samples": n, "lags": lags,
                           "lag_seconds": period, "confidence": CONFIDENCE}
    outputs = [("theta", 0, log.theta)] if log.kind != "clamped" else []
    outputs.append(("wheel", 2, log.wheel))
    current = np.interp(grid, log.t, log.current)
    for name, column, measured in outputs:
        e = measured - x[:, column]
        if not np.isfinite(e).all():
            out[name] = {"status": "diverged"}
            continue
        out[name] = {"status": "ok", **_correlations(np.interp(grid, log.t, e), current, lags)}
    return out


def bearing_torque(p: np.ndarray, speed: np.ndarray, torque_constant: float) -> np.ndarray:
    """Friction torque of the bearing [N·m] at wheel speeds ``speed`` [rad/s]: k times the
    current that holds the clamped wheel there (the model's own accelerations, which are
    linear in the current)."""
    out = np.empty(len(speed))
    work = model.work_vector(p)  # the constants with their friction law blocks
    for i, w in enumerate(speed):
        _, at_zero = model._accel(work, model.CLAMPED, 0.0, 0.0, float(w), 0.0)
        _, at_one = model._accel(work, model.CLAMPED, 0.0, 0.0, float(w), 1.0)
        out[i] = -at_zero / (at_one - at_zero) * torque_constant
    return out


def pivot_torque(p: np.ndarray, speed: np.ndarray, torque_constant: float) -> np.ndarray:
    """Friction torque of the pivot [N·m] at pendulum speeds ``speed`` [rad/s]: J = −k/b1
    times the deceleration of the free pendulum there (upright, wheel at rest, no current)."""
    inertia = -torque_constant / p[1]
    work = model.work_vector(p)
    return np.array([-model._accel(work, model.FREE, 0.0, float(w), 0.0, 0.0)[0] * inertia
                     for w in speed])


def steady_points(logs: list[Log], p: np.ndarray, torque_constant: float) -> list[dict[str, Any]]:
    """Per clamped log, its friction point (see the module): file, speed [rad/s], torque
    [N·m], current [A] and the acceleration left ω̇ [rad/s²] over the final window."""
    points = []
    ratio = p[1] + p[2]  # k/J_r: the clamped wheel's acceleration per ampere
    for log in logs:
        if log.kind != "clamped":
            continue
        end = log.t[-1]
        window = log.t >= end - STEADY_WINDOW
        if window.sum() < 10:
            continue
        middle = 0.5 * (log.t[window][0] + end)
        t = log.t[window] - middle
        c2, c1, _ = np.polyfit(t, log.wheel[window], 2)
        # At the window's middle, where a quadratic's slope and curvature are both right to
        # second order in the window over the spin-up's time constant.
        speed, acceleration = float(c1), float(2.0 * c2)
        current = float(np.mean(log.current[window]))
        points.append({"file": log.file, "speed": speed, "acceleration": acceleration,
                       "current": current,
                       "torque": torque_constant * (current - acceleration / ratio)})
    return points


def friction_curves(logs: list[Log], p: np.ndarray, torque_constant: float,
                    points: int = 101) -> dict[str, Any]:
    """Both joints' friction torque over the speeds the logs reached (JSON-able), and the
    clamped runs' points."""
    wheel_top = max([float(np.max(np.abs(np.diff(log.wheel) / np.diff(log.t))))
                     for log in logs] or [1.0])
    free = [log for log in logs if log.kind != "clamped"]
    pivot_top = max([float(np.max(np.abs(np.diff(log.theta) / np.diff(log.t))))
                     for log in free] or [1.0])
    # The raw differences of a quantised angle overshoot; the curves stop at 1.2× the
    # steady points' speed or the logs' largest difference, whichever is smaller.
    steady = steady_points(logs, p, torque_constant)
    if steady:
        wheel_top = min(wheel_top, 1.2 * max(abs(s["speed"]) for s in steady))
    wheel = np.linspace(-wheel_top, wheel_top, points)
    pivot = np.linspace(-pivot_top, pivot_top, points)
    return {
        "bearing": {"speed": wheel.tolist(),
                    "torque": bearing_torque(p, wheel, torque_constant).tolist()},
        "pivot": {"speed": pivot.tolist(),
                  "torque": pivot_torque(p, pivot, torque_constant).tolist()},
        "steady_points": steady,
        "torque_constant": torque_constant,
    }


def diagnostics(logs: list[Log], p: np.ndarray, torque_constant: float) -> dict[str, Any]:
    """``identify --json``'s ``diagnostics``: whiteness per log and the friction curves."""
    return {"whiteness": [whiteness(log, p) for log in logs],
            "friction": friction_curves(logs, p, torque_constant)}


def draw_whiteness(auto_ax: Any, cross_ax: Any, item: dict[str, Any]) -> None:
    """Draw one log's correlations (an item of :func:`whiteness`) with their 95 % bands."""
    name = Path(item["file"]).name
    for ax, key, title in ((auto_ax, "autocorrelation", "residual autocorrelation"),
                           (cross_ax, "cross_correlation", "residual × current")):
        band = 0.0
        for output, style in (("theta", "-"), ("wheel", "--")):
            data = item.get(output)
            if not data or data.get("status") != "ok":
                continue
            values = np.array(data[key])
            shift = 0 if key == "autocorrelation" else item["lags"]
            q, limit = (("q_auto", "q_auto_limit") if key == "autocorrelation"
                        else ("q_cross", "q_cross_limit"))
            ax.plot((np.arange(len(values)) - shift) * item["lag_seconds"] * 1e3, values,
                    style, lw=1.0, label=f"{output}: Q {data[q]:.3g} (white < {data[limit]:.3g})")
            band = max(band, data["band"])
        ax.axhspan(-band, band, color="0.8", label="95 % band of white residuals")
        ax.set_title(f"{name}: {title}", fontsize=9)
        ax.set_xlabel("lag [ms]")
        ax.legend(fontsize=7)


def draw_friction(bearing_ax: Any, pivot_ax: Any, friction: dict[str, Any]) -> None:
    """Draw :func:`friction_curves`: torque against speed per joint, the clamped runs'
    points on the bearing's."""
    for ax, joint, label in ((bearing_ax, "bearing", "bearing (wheel)"),
                             (pivot_ax, "pivot", "pivot (pendulum)")):
        ax.plot(friction[joint]["speed"], friction[joint]["torque"], lw=1.2,
                label="fitted law")
        ax.set_title(f"friction torque, {label}", fontsize=9)
        ax.set_xlabel("speed [rad/s]")
        ax.set_ylabel("torque [N·m]")
    for point in friction["steady_points"]:
        bearing_ax.plot(point["speed"], point["torque"], "o", ms=6,
                        label=f"{Path(point['file']).name} (ω̇ {point['acceleration']:.2g} "
                              "rad/s²)")
    bearing_ax.legend(fontsize=7)
    pivot_ax.legend(fontsize=7)
