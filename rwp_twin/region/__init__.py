"""The catching region: which initial states the loop catches, mapped and drawn.

The map over a grid on the batch (:mod:`~rwp_twin.region.map`) and its figure
(:mod:`~rwp_twin.region.plot`). Docs: docs/region.md.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from rwp_twin.region.map import RegionMap as RegionMap
    from rwp_twin.region.map import catching_map as catching_map
    from rwp_twin.region.plot import save_region_plot as save_region_plot

_EXPORTS = {
    "RegionMap": "rwp_twin.region.map",
    "catching_map": "rwp_twin.region.map",
    "save_region_plot": "rwp_twin.region.plot",
}
"""Re-exported name -> the module that defines it."""

__all__ = [
    "RegionMap",
    "catching_map",
    "save_region_plot",
]

_SUBMODULES = ("map", "plot")

if not TYPE_CHECKING:  # mypy sees the imports above; an unknown name stays an error for it

    def __getattr__(name: str) -> Any:
        """Import a re-exported name's module on first use (a light module of this package
        does not pull in the heavy ones)."""
        module = _EXPORTS.get(name)
        if module is None:
            raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
        value = getattr(importlib.import_module(module), name)
        globals()[name] = value
        return value

    def __dir__() -> list[str]:
        return sorted([*globals(), *__all__, *_SUBMODULES])
