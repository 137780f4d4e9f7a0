"""PNG figures of identification and offline estimation, one row of panels per log.

:func:`plot_fit`: measured against predicted θ, wheel angle and current (``identify
--plot``); :func:`plot_estimates`: an estimator's θ̇, θ̇_r and d̂ against the smoothed
references (``estimate --plot``). Both share the figure's layout and its writing.
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import numpy as np

from rwp_twin.errors import UserError
from rwp_twin.identify.fit import Prepared
from rwp_twin.identify.logs import Log
from rwp_twin.identify.model import Lumped


@contextmanager
def _rows(path: str | Path, count: int, columns: int = 3) -> Iterator[Any]:
    """Axes of ``count`` rows of ``columns`` panels; the figure is written to ``path`` on
    exit. A panel without its own x label gets "t [s]"."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(count, columns, figsize=(5 * columns, 3.0 * count), squeeze=False)
    try:
        yield axes
        for row in axes:
            for ax in row:
                if not ax.get_xlabel():
                    ax.set_xlabel("t [s]")
                ax.grid(alpha=0.3)
        fig.tight_layout()
        fig.savefig(path, dpi=80)
    except OSError as exc:
        raise UserError(f"{path}: cannot write: {exc.strerror}") from None
    finally:
        plt.close(fig)


def plot_fit(path: str | Path, logs: list[tuple[Log, str]], lumped: Lumped,
             diagnostics: dict[str, Any] | None = None) -> None:
    """Write a PNG: per log (``(log, role)`` with role "fit" or "validation") θ and θ_r.

    Clamped logs show only the wheel; each panel names the file and its RMS. With
    ``diagnostics`` (:func:`rwp_twin.identify.diagnostics.diagnostics` of the fitted
    logs, which come first in ``logs``) each of their rows gains the residuals'
    autocorrelation and cross-correlation with the current, and a last row draws the
    friction laws with the clamped runs' points.
    """
    columns = 3 if diagnostics is None else 5
    with _rows(path, len(logs) + (diagnostics is not None), columns) as axes:
        for row, (log, role) in zip(axes, logs, strict=False):
            _fit_row(row, log, role, lumped)
        if diagnostics is not None:
            from rwp_twin.identify.diagnostics import draw_friction, draw_whiteness

            # The fit's items are per fitted piece; a row shows its file's first piece.
            items: dict[str, Any] = {}
            for item in diagnostics["whiteness"]:
                items.setdefault(item["file"], item)
            for row, (log, role) in zip(axes, logs, strict=False):
                if role == "fit" and log.file in items:
                    draw_whiteness(row[3], row[4], items[log.file])
                else:
                    row[3].axis("off")
                    row[4].axis("off")
            last = axes[len(logs)]
            for ax in last[2:]:
                ax.axis("off")
            draw_friction(last[0], last[1], diagnostics["friction"])


def _fit_row(row: Any, log: Log, role: str, lumped: Lumped) -> None:
    x = Prepared.of(log).simulate(lumped.vector())
    t = log.t - log.t[0]
    name = Path(log.file).name
    ax = row[0]
    if log.kind == "clamped":
        ax.text(0.5, 0.5, "pendulum clamped", ha="center", va="center",
                transform=ax.transAxes)
    else:
        rms = np.sqrt(np.mean((x[:, 0] - log.theta) ** 2))
        ax.plot(t, log.theta, label="measured", lw=1.2)
        ax.plot(t, x[:, 0], "--", label="predicted", lw=1.0)
        ax.set_title(f"{name} ({role}): θ, RMS {rms:.4f} rad", fontsize=9)
        ax.legend(fontsize=8)
    ax.set_ylabel("θ [rad]")
    ax = row[1]
    rms = np.sqrt(np.mean((x[:, 2] - log.wheel) ** 2))
    ax.plot(t, log.wheel - log.wheel[0], label="measured", lw=1.2)
    ax.plot(t, x[:, 2] - x[0, 2], "--", label="predicted", lw=1.0)
    ax.set_title(f"{name} ({role}): wheel angle, RMS {rms:.3f} rad", fontsize=9)
    ax.set_ylabel("θ_r − θ_r(0) [rad]")
    ax.legend(fontsize=8)
    ax = row[2]
    if log.reference is not None:
        ax.plot(t, log.reference, label="reference", lw=0.8)
    ax.plot(t, log.current, label="measured (model input)", lw=0.8)
    ax.set_title(f"{name}: current", fontsize=9)
    ax.set_ylabel("I [A]")
    ax.legend(fontsize=8)


def plot_estimates(path: str | Path, results: list[dict[str, Any]], name: str) -> None:
    """Write a PNG: per log (rows of :func:`rwp_twin.identify.offline.compare`) the
    estimator ``name``'s θ̇ and θ̇_r against the smoothed references, and its d̂."""
    with _rows(path, len(results)) as axes:
        for row, result in zip(axes, results, strict=True):
            t = result["t"] - result["t"][0]
            label = Path(result["file"]).name
            for ax, est, ref, title in (
                (row[0], "theta_dot_hat", "theta_dot_reference", "θ̇"),
                (row[1], "wheel_speed_hat", "wheel_speed_reference", "θ̇_r"),
            ):
                ax.plot(t, result[ref], label="smoothed finite difference", lw=1.2)
                ax.plot(t, result[est], "--", label=name, lw=1.0)
                ax.set_title(f"{label}: {title}", fontsize=9)
                ax.set_ylabel(f"{title} [rad/s]")
                ax.legend(fontsize=8)
            row[2].plot(t, result["bias_hat"], lw=1.0)
            row[2].set_title(f"{label}: bias estimate", fontsize=9)
            row[2].set_ylabel("d̂ [rad]")
