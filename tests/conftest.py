"""Fixtures and checks shared by the whole suite.

The browser fixtures live here rather than imported into each browser module: a
fixture imported into a module is that module's own, so each module launched its
own Chromium; defined once here, the session-scoped browser is launched once.

`make test` runs the suite in two steps (docs/testing.md): ``-n 2 -m "not serial"``
on pytest-xdist, then ``-m serial`` alone. A test that drives Chromium must be in
the serial step; collection stops with the test's name when one is not marked.
"""

from __future__ import annotations

import pytest
from browser import browser_page, chromium_browser

__all__ = ["browser_page", "chromium_browser"]

BROWSER_FIXTURES = frozenset({"browser_page", "chromium_browser"})


@pytest.hookimpl(tryfirst=True)  # before `-m` deselects: an unmarked one must not slip by
def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    unmarked = [
        item.nodeid
        for item in items
        if BROWSER_FIXTURES & set(getattr(item, "fixturenames", ()))
        and item.get_closest_marker("serial") is None
    ]
    if unmarked:
        raise pytest.UsageError(
            "browser tests must be marked serial (pytest.mark.serial, docs/testing.md): "
            + ", ".join(unmarked)
        )
