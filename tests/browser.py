"""Real-browser testing: Debian's Chromium driven by Playwright for Python.

No browser is downloaded: Playwright launches ``/usr/bin/chromium`` (apt
package ``chromium``) through ``executable_path``. When the browser or
Playwright is missing, a test using these fixtures FAILS if the environment
variable ``CI`` is ``"true"`` (CI must run it) and is skipped otherwise.

Its fixtures reach every test through ``tests/conftest.py``; name ``browser_page`` as a
test's argument.
Screenshots go to ``test-artifacts/`` (git-ignored) via :func:`artifact_path`.
"""

from __future__ import annotations

import os
import shutil
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

CHROMIUM_FLAGS = (
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    # WebGL through SwiftShader: software rendering, slow (1–2 fps) but correct.
    "--use-angle=swiftshader",
    "--enable-unsafe-swiftshader",
    "--disable-background-networking",
    "--disable-component-update",
    "--no-first-run",
)
"""Launch flags that work on a headless machine without a GPU (../shared/notes/viser.md)."""
VIEWPORT = {"width": 1400, "height": 900}
"""Page size: every pixel of the 3D view costs CPU under software WebGL."""
ARTIFACTS = Path(__file__).resolve().parent.parent / "test-artifacts"


def chromium_executable() -> str | None:
    """Path of Debian's Chromium, or None."""
    found = shutil.which("chromium")
    if found:
        return found
    return "/usr/bin/chromium" if Path("/usr/bin/chromium").exists() else None


def unavailable(reason: str) -> None:
    """Fail under CI (the browser test must run there), skip elsewhere."""
    if os.environ.get("CI") == "true":
        pytest.fail(f"{reason} (CI=true: the browser test must run; "
                    "install it with `apt-get install -y chromium`)")
    pytest.skip(reason)


def artifact_path(name: str) -> Path:
    """``test-artifacts/<name>``, creating the folder."""
    ARTIFACTS.mkdir(exist_ok=True)
    return ARTIFACTS / name


@pytest.fixture(scope="session")
def chromium_browser() -> Iterator[Any]:
    """A headless Chromium (Playwright ``Browser``) shared by the session's tests: one launch
    for every browser module (each test still gets a fresh context from :func:`browser_page`)."""
    executable = chromium_executable()
    if executable is None:
        unavailable("Chromium not found (Debian package chromium)")
    try:
        from playwright.sync_api import sync_playwright
    except ImportError:
        unavailable("Playwright for Python is not installed")
    with sync_playwright() as playwright:
        browser = playwright.chromium.launch(
            executable_path=executable, args=list(CHROMIUM_FLAGS), headless=True
        )
        try:
            yield browser
        finally:
            browser.close()


@pytest.fixture
def browser_page(chromium_browser: Any) -> Iterator[Any]:
    """A fresh page (own context) in the shared browser, closed after the test."""
    context = chromium_browser.new_context(viewport=VIEWPORT)
    page = context.new_page()
    try:
        yield page
    finally:
        context.close()


# Wall-clock times [ms] of the page's pointer moves, stamped by the page itself.
_STAMP_MOVES = """() => {
  window.__moves = [];
  document.addEventListener('pointermove', () => window.__moves.push(Date.now()), true);
}"""


def drag_slider(page, uuid: str, value: float, low: float, high: float) -> float:
    """Drag the slider's thumb to ``value`` with the mouse; wall time [s] of the page's last
    pointer event (the one that set the final value)."""
    thumb = page.locator(f"[id='{uuid}'] [role=slider]")
    track = page.locator(f"[id='{uuid}'] .mantine-Slider-track")
    thumb.scroll_into_view_if_needed()
    box, start = track.bounding_box(), thumb.bounding_box()
    x = box["x"] + box["width"] * (value - low) / (high - low)
    y = start["y"] + 0.5 * start["height"]
    page.evaluate(_STAMP_MOVES)
    page.mouse.move(start["x"] + 0.5 * start["width"], y)
    page.mouse.down()
    page.mouse.move(x, y, steps=5)
    page.mouse.up()
    return page.evaluate("() => window.__moves[window.__moves.length - 1]") / 1e3


def slider_value(page, uuid: str) -> float:
    """The value the page's slider ``uuid`` shows (its thumb's aria-valuenow). After a drag
    this is the last value the page sent: the server sees the drag's steps one by one, and
    a wait for "the server's value equals the loop's" may end on one of the steps."""
    return float(page.locator(f"[id='{uuid}'] [role=slider]").first
                 .get_attribute("aria-valuenow"))


def text_box(page, handle, index: int = 0):
    """The ``index``-th text box of the viser input ``handle``: viser gives Mantine's <input>
    an id of its own, and only the row's label names the handle (``label[for=uuid]``)."""
    uuid = handle._impl.uuid
    row = f"//label[@for='{uuid}']/ancestor::div[contains(@class, 'mantine-Flex-root')][1]"
    return page.locator(f"xpath=//*[@id='{uuid}']//input[not(@type='hidden')] | "
                        f"{row}//input[not(@type='hidden')]").nth(index)


def dispatch_click(locator, timeout: float = 120.0) -> None:
    """Click ``locator`` by dispatching the DOM event (React handles it as a click): no
    pointer geometry, so a notification lying over it or a page that re-renders 30 times a
    second under software WebGL cannot make Playwright wait for an "actionable" element."""
    locator.first.wait_for(timeout=timeout * 1e3)
    locator.first.dispatch_event("click", timeout=timeout * 1e3)


def mouse_click(page, locator, timeout: float = 180.0) -> None:
    """Click the middle of ``locator`` with the mouse, retrying while the busy page moves it
    (a Mantine tab switches on a real pointer click, not on a dispatched click event)."""
    import time

    from playwright.sync_api import Error as PlaywrightError

    deadline = time.monotonic() + timeout
    while True:
        try:
            locator.first.scroll_into_view_if_needed(timeout=20_000)
            box = locator.first.bounding_box(timeout=20_000)
            if box is not None:
                page.mouse.click(box["x"] + 0.5 * box["width"], box["y"] + 0.5 * box["height"])
                return
        except PlaywrightError:
            pass
        if time.monotonic() > deadline:
            raise AssertionError(f"could not click {locator} within {timeout:g} s")


def poll(page, predicate, timeout: float, what: str, state=None):
    """``predicate()``'s first truthy value, polled every 250 ms on the page's own timer (so
    the page keeps rendering), or an AssertionError saying what was waited for and, with
    ``state``, what was seen last: software WebGL makes every page slow on this machine."""
    import time

    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        value = predicate()
        if value:
            return value
        page.wait_for_timeout(250)
    raise AssertionError(f"timed out after {timeout:g} s waiting for {what}"
                         + (f" ({state()})" if state is not None else ""))
