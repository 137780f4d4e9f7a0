"""Measured against predicted traces per log, one row per file (θ, wheel angle, current)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from rwp_twin.errors import UserError
from rwp_twin.identify.fit import Prepared
from rwp_twin.identify.logs import Log
from rwp_twin.identify.model import Lumped


def plot_fit(path: str | Path, logs: list[tuple[Log, str]], lumped: Lumped) -> None:
    """Write a PNG: per log (``(log, role)`` with role "fit" or "validation") θ and θ_r.

    Clamped logs show only the wheel; each panel names the file and its RMS.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(len(logs), 3, figsize=(15, 3.0 * len(logs)), squeeze=False)
    for row, (log, role) in zip(axes, logs, strict=True):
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
        for ax in row:
            ax.set_xlabel("t [s]")
            ax.grid(alpha=0.3)
    fig.tight_layout()
    try:
        fig.savefig(path, dpi=80)
    except OSError as exc:
        raise UserError(f"{path}: cannot write: {exc.strerror}") from None
    finally:
        plt.close(fig)
