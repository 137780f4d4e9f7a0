"""Plots of a finished study: success rate against each factor, heatmaps over pairs of factors.

Grid factors are shown at their grid values, named choices (estimator,
material) as categories, random factors in equal-count bins (deciles when
there are enough scenarios). The success rate of a bin comes with its 95 %
Wilson interval, which stays inside [0, 1] and is honest for small counts.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from itertools import combinations
from pathlib import Path
from typing import Any

import numpy as np

from rwp_twin.errors import UserError

MAX_GRID_LEVELS = 24
"""A numeric factor with at most this many distinct values is plotted per value."""
RANDOM_BINS = 10
"""Bins of a random factor (fewer when there are few scenarios)."""
MAX_HEATMAP_FACTORS = 6
"""Heatmaps for the pairs among the first this many varying factors (15 pairs)."""
Z95 = 1.959963984540054
"""Two-sided 95 % normal quantile."""


@dataclass(frozen=True)
class Binned:
    """One factor cut into levels: a label per level and each row's level."""

    name: str
    labels: list[str]
    centres: np.ndarray | None
    """Numeric position of each level (None for named choices)."""
    level: np.ndarray
    """Level of every row (int)."""


def wilson(successes: np.ndarray, trials: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """95 % Wilson score interval (low, high) of a success fraction."""
    n = np.maximum(trials, 1)
    p = successes / n
    denominator = 1 + Z95**2 / n
    centre = (p + Z95**2 / (2 * n)) / denominator
    half = Z95 * np.sqrt(p * (1 - p) / n + Z95**2 / (4 * n**2)) / denominator
    return centre - half, centre + half


def bin_factor(name: str, values: np.ndarray, random: bool) -> Binned:
    """Levels of one factor column; see the module docstring."""
    if values.dtype.kind in "OUS":
        labels, level = np.unique(values.astype(str), return_inverse=True)
        return Binned(name, list(labels), None, level)
    values = values.astype(float)
    unique = np.unique(values)
    if not random or (len(unique) <= MAX_GRID_LEVELS and len(unique) < len(values) / 4):
        level = np.searchsorted(unique, values)
        return Binned(name, [f"{v:.4g}" for v in unique], unique, level)
    count = max(2, min(RANDOM_BINS, len(values) // 20))
    edges = np.unique(np.quantile(values, np.linspace(0, 1, count + 1)))
    level = np.clip(np.searchsorted(edges, values, side="right") - 1, 0, len(edges) - 2)
    centres = np.array([values[level == k].mean() for k in range(len(edges) - 1)])
    return Binned(name, [f"{c:.4g}" for c in centres], centres, level)


def varying_factors(columns: dict[str, np.ndarray], info: dict[str, Any]) -> list[Binned]:
    """Every factor of the manifest that varies, binned."""
    return [
        bin_factor(f["name"], columns[f["name"]], f["kind"] not in ("grid", "linspace"))
        for f in info["factors"]
        if f["name"] in columns
    ]


def success_by_level(success: np.ndarray, level: np.ndarray, levels: int) -> tuple[np.ndarray, ...]:
    """(rate, trials, low, high) per level."""
    trials = np.bincount(level, minlength=levels).astype(float)
    wins = np.bincount(level, weights=success.astype(float), minlength=levels)
    rate = np.divide(wins, trials, out=np.full(levels, np.nan), where=trials > 0)
    low, high = wilson(wins, trials)
    return rate, trials, low, high


def plot_success_by_factor(
    columns: dict[str, np.ndarray], factors: list[Binned], title: str, path: Path
) -> Path:
    """One panel per factor: success rate [%] against the factor, with 95 % intervals."""
    from matplotlib.figure import Figure

    cols = min(3, len(factors))
    rows = math.ceil(len(factors) / cols)
    fig = Figure(figsize=(4.6 * cols, 3.4 * rows), dpi=110, layout="constrained")
    for k, factor in enumerate(factors):
        ax = fig.add_subplot(rows, cols, k + 1)
        rate, _, low, high = success_by_level(columns["success"], factor.level, len(factor.labels))
        x = factor.centres if factor.centres is not None else np.arange(len(factor.labels))
        ax.fill_between(x, 100 * low, 100 * high, alpha=0.25, color="C0", step=None)
        ax.plot(x, 100 * rate, "o-", color="C0")
        if factor.centres is None:
            ax.set_xticks(x, factor.labels, rotation=20)
        ax.set_ylim(-3, 103)
        ax.set_xlabel(factor.name)
        ax.set_ylabel("success [%]")
        ax.grid(True, alpha=0.3)
    fig.suptitle(f"{title}: success rate against each factor (band: 95 % interval)")
    return _save(fig, path)


def plot_heatmaps(
    columns: dict[str, np.ndarray], factors: list[Binned], title: str, path: Path
) -> Path | None:
    """Success rate over each pair of factors; None when fewer than two factors vary."""
    from matplotlib.figure import Figure

    pairs = list(combinations(factors[:MAX_HEATMAP_FACTORS], 2))
    if not pairs:
        return None
    cols = min(3, len(pairs))
    rows = math.ceil(len(pairs) / cols)
    fig = Figure(figsize=(5.0 * cols, 4.0 * rows), dpi=110, layout="constrained")
    image = None
    for k, (a, b) in enumerate(pairs):
        ax = fig.add_subplot(rows, cols, k + 1)
        cells = len(a.labels) * len(b.labels)
        rate, _, _, _ = success_by_level(
            columns["success"], b.level * len(a.labels) + a.level, cells
        )
        grid = rate.reshape(len(b.labels), len(a.labels))
        image = ax.imshow(
            100 * grid, origin="lower", aspect="auto", cmap="viridis", vmin=0, vmax=100
        )
        ax.set_xticks(range(len(a.labels)), a.labels, rotation=45, fontsize=7)
        ax.set_yticks(range(len(b.labels)), b.labels, fontsize=7)
        ax.set_xlabel(a.name)
        ax.set_ylabel(b.name)
        if cells <= 100:
            for (i, j), value in np.ndenumerate(grid):
                if math.isfinite(value):
                    ax.text(
                        j,
                        i,
                        f"{100 * value:.0f}",
                        ha="center",
                        va="center",
                        fontsize=7,
                        color="white" if value < 0.6 else "black",
                    )
    fig.suptitle(f"{title}: success rate [%] over pairs of factors")
    if image is not None:
        fig.colorbar(image, ax=fig.axes, shrink=0.8, label="success [%]")
    return _save(fig, path)


def _save(fig: Any, path: Path) -> Path:
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fig.savefig(path, format="png")
    except OSError as exc:
        raise UserError(f"{path}: cannot write: {exc.strerror}") from None
    return path


def draw_report(out: Path) -> list[Path]:
    """Redraw ``out/plots/*.png`` and ``out/summary.csv`` from ``out/results.parquet``."""
    from rwp_twin.studies import store

    columns, info = store.read_results(out)
    store.write_summary(out, store.summarise(columns, info))
    factors = varying_factors(columns, info)
    title = info.get("name", out.name)
    if not factors:
        return []
    paths = [plot_success_by_factor(columns, factors, title, out / "plots" / "success.png")]
    heatmap = plot_heatmaps(columns, factors, title, out / "plots" / "heatmaps.png")
    if heatmap is not None:
        paths.append(heatmap)
    return paths
