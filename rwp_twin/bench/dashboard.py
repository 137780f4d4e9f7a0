"""``rwp-twin bench dashboard``: what the dashboard costs and what a client receives.

One loop process (simulated plant, encoder bias δ = 0.01 rad so that the wheel
spins and every frame moves the twin; or with ``--rig FILE`` a CAN rig, armed)
and, in this process, phases of ``--duration`` seconds each:

1. ``loop alone``: no dashboard; the loop's own timing is the baseline;
2. ``dashboard + ws client``: the dashboard publishing, a scripted websocket
   client (:mod:`rwp_twin.dashboard.probe`) counting scene and chart updates;
3. ``+ chromium`` (``--browser``): headless Chromium on the dashboard too, ``--pages``
   pages of it (each in a context of its own, as two people's browsers would be).

For each phase: updates per second at the client, CPU of the publishing thread
and of the whole dashboard process (viser's threads included) as a fraction of
one core, the browser's CPU, the slowest page's lag (the localStorage round trip of
:mod:`rwp_twin.dashboard.pace`) with the frame rate the publisher kept to it,
and the loop's lateness percentiles with their ratio to phase 1; with Chromium, each
page's load time from ``goto`` to its panel shown (figures of one run on a shared
machine; nothing here passes or fails).
"""

from __future__ import annotations

import argparse
import contextlib
import math
import os
import shutil
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np

from rwp_twin import checks
from rwp_twin.bench.loop import RATIO_FLOOR_US
from rwp_twin.commands import options
from rwp_twin.commands.common import add_params_options, params_from_args, write_json
from rwp_twin.dashboard.app import Dashboard
from rwp_twin.dashboard.launch import LoopRequest, start, stop_owned
from rwp_twin.dashboard.probe import Probe
from rwp_twin.dashboard.runtime_link import RuntimeLink
from rwp_twin.errors import UserError
from rwp_twin.shipped import rig_names_text

BIAS = 0.01
"""Encoder bias during the benchmark [rad]: the wheel settles at −δ·k1/k3, never still."""
MAX_PAGES = 4
"""Most Chromium pages ``--pages`` opens (each software-WebGL page takes most of a core)."""
CHROMIUM_FLAGS = (
    "--headless", "--no-sandbox", "--disable-gpu", "--use-angle=swiftshader",
    "--enable-unsafe-swiftshader", "--disable-background-networking",
    "--disable-component-update", "--no-first-run",
)


def register(targets: argparse._SubParsersAction) -> None:
    """Add the ``dashboard`` target."""
    parser = targets.add_parser("dashboard", help="dashboard update rates, CPU and loop timing")
    add_params_options(parser)
    add = parser.add_argument
    options.add_duration(parser, default=10.0, help="seconds per phase, at least 1 (10)")
    add("--browser", action="store_true", help="add a phase with headless Chromium attached")
    add("--pages", type=int, default=1,
        help=f"Chromium pages in that phase, 1–{MAX_PAGES} (1); the lag shown is the "
             "slowest page's")
    options.add_rig(parser, "run on this CAN rig file, or shipped rig by name "
                    f"({rig_names_text()}), instead of the simulated plant (armed, no bias "
                    "injected)")
    options.add_json(parser, help="also write the figures as JSON")
    parser.set_defaults(func=run)


def _cpu_seconds(pid: int) -> float:
    """user + system CPU time of process ``pid`` [s] (0 if it is gone)."""
    try:
        fields = open(f"/proc/{pid}/stat").read().rsplit(")", 1)[1].split()
    except OSError:
        return 0.0
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def _descendants(pid: int) -> list[int]:
    """Every process below ``pid`` (Linux /proc)."""
    children: dict[int, list[int]] = {}
    for entry in os.listdir("/proc"):
        if entry.isdigit():
            with contextlib.suppress(OSError, IndexError, ValueError):
                ppid = int(open(f"/proc/{entry}/stat").read().rsplit(")", 1)[1].split()[1])
                children.setdefault(ppid, []).append(int(entry))
    out, todo = [], [pid]
    while todo:
        kids = children.get(todo.pop(), [])
        out += kids
        todo += kids
    return out


def _loop_timing(link: RuntimeLink, reset: bool = False) -> dict[str, Any]:
    return link.client.request("timing", reset=reset)


def _measure(link: RuntimeLink, board: Dashboard | None, probe: Probe | None,
             seconds: float, browser_pids: list[int]) -> dict[str, Any]:
    """One phase: client rates, CPU fractions and the loop's timing over ``seconds``."""
    _loop_timing(link, reset=True)
    stats = board.publisher.stats if board is not None else None
    cpu0, wall0 = time.process_time(), time.perf_counter()
    pub0 = stats.cpu if stats else 0.0
    browser0 = sum(_cpu_seconds(p) for p in browser_pids)
    lags: list[float] = []
    paced: list[float] = []
    done = threading.Event()

    def sample() -> None:  # the pages' lag and the rate the publisher keeps to it
        while board is not None and not done.wait(0.25):
            lags.append(board.page_lag.seconds())
            pace = board.publisher.pace if board.publisher is not None else None
            paced.append(pace.rate if pace is not None else math.nan)

    sampler = threading.Thread(target=sample, daemon=True)
    sampler.start()
    rates = probe.rates(seconds) if probe is not None else {}
    if probe is None:
        time.sleep(seconds)
    done.set()
    sampler.join()
    wall = time.perf_counter() - wall0
    out: dict[str, Any] = {
        "client_rates": rates,
        "dashboard_cpu": (time.process_time() - cpu0) / wall if board else 0.0,
        "publisher_cpu": (stats.cpu - pub0) / wall if stats else 0.0,
        "browser_cpu": (sum(_cpu_seconds(p) for p in browser_pids) - browser0) / wall,
        "loop": _loop_timing(link),
        "page_lag_s": {"p50": float(np.median(lags)), "max": max(lags)} if lags else None,
        "pages_measured": len(board.page_lag.answered()) if board is not None else 0,
        "paced_hz": float(np.median(paced)) if paced else None,
    }
    return out


@contextlib.contextmanager
def _chromium_pages(url: str, count: int) -> Iterator[tuple[list[int], list[float]]]:
    """A headless Chromium with ``count`` pages on ``url``, each in a browser context of its
    own; once every page shows the GUI, yields the browser's process ids and each page's
    load time: from its ``goto`` to its panel shown [s] (the pages load at once, sharing
    the CPU; a page found shown after an earlier one's wait counts until then)."""
    executable = shutil.which("chromium")
    if executable is None:
        raise UserError("--browser: Chromium not found (apt-get install -y chromium)")
    from playwright.sync_api import sync_playwright

    with sync_playwright() as playwright:
        browser = playwright.chromium.launch(executable_path=executable,
                                             args=list(CHROMIUM_FLAGS), headless=True)
        try:
            pages = [browser.new_context(viewport={"width": 1400, "height": 900}).new_page()
                     for _ in range(count)]
            opened = []
            for page in pages:
                opened.append(time.perf_counter())
                page.goto(url)
            loads = []
            for page, since in zip(pages, opened, strict=True):
                page.get_by_text("Sizing", exact=True).first.wait_for(timeout=120_000)
                loads.append(time.perf_counter() - since)
            pids = [p for p in _descendants(os.getpid())
                    if "chrom" in open(f"/proc/{p}/comm").read()]
            yield pids, loads
        finally:
            browser.close()


PAGES_MEASURED_WITHIN_S = 120.0
"""How long the Chromium phase waits for every page's first lag figure [s] (a page answers
from behind its backlog: seconds on a loaded machine)."""


def _wait_measured(board: Dashboard, pages: int) -> None:
    """Return once the dashboard has a lag figure from each of ``pages`` pages, so that the
    phase measures them all; after :data:`PAGES_MEASURED_WITHIN_S` a UserError."""
    deadline = time.monotonic() + PAGES_MEASURED_WITHIN_S
    while len(board.page_lag.answered()) < pages:
        if time.monotonic() > deadline:
            raise UserError(f"--pages {pages}: {len(board.page_lag.answered())} of the pages "
                            f"answered the lag probe within {PAGES_MEASURED_WITHIN_S:g} s")
        time.sleep(0.1)


def _phases(args: argparse.Namespace, link: RuntimeLink) -> dict[str, dict[str, Any]]:
    seconds = args.duration
    phases = {"loop alone": _measure(link, None, None, seconds, [])}
    board = Dashboard(link, port=0)
    try:
        url = board.url
        with Probe(board.websocket_url) as probe:
            time.sleep(1.0)  # backlog first
            phases["dashboard + ws client"] = _measure(link, board, probe, seconds, [])
            if args.browser:
                with _chromium_pages(url, args.pages) as (pids, loads):
                    _wait_measured(board, args.pages)
                    time.sleep(2.0)
                    phases["+ chromium"] = _measure(link, board, probe, seconds, pids)
                    phases["+ chromium"]["page_load_s"] = loads
    finally:
        board.stop()
    return phases


def _print(phases: dict[str, dict[str, Any]]) -> None:
    base = phases["loop alone"]["loop"]["lateness_us"]
    for name, figures in phases.items():
        loop = figures["loop"]
        late, compute = loop["lateness_us"], loop["compute_us"]
        # Floored at 1 µs like `bench loop`: a spinning loop's sub-µs lateness is the clock read.
        ratio = max(late["p99"], RATIO_FLOOR_US) / max(base["p99"], RATIO_FLOOR_US)
        print(f"{name}:")
        print(f"  loop lateness p50 {late['p50']:.1f} µs, p99 {late['p99']:.1f} µs "
              f"({ratio:.2f}× alone), p99.9 {late['p999']:.0f} µs, max {late['max']:.0f} µs; "
              f"compute p99 {compute['p99']:.0f} µs; overruns {loop['overruns']} of "
              f"{loop['ticks']} ticks")
        rates = figures["client_rates"]
        if rates:
            charts = [v for k, v in rates.items() if k.startswith("plot:") and v > 0]
            print(f"  at the client: scene {rates['scene']:.1f}/s, charts "
                  f"{min(charts):.1f}–{max(charts):.1f}/s ({len(charts)} streaming), "
                  f"{rates['bytes'] / 1e6:.2f} MB/s")
            print(f"  CPU (1.0 = one core): publisher thread {figures['publisher_cpu']:.3f}, "
                  f"dashboard process {figures['dashboard_cpu']:.3f}"
                  + (f", chromium {figures['browser_cpu']:.2f}" if figures["browser_cpu"] else ""))
        loads = figures.get("page_load_s")
        if loads:
            print("  page load (goto to the panel shown) "
                  + ", ".join(f"{load:.1f} s" for load in loads))
        lag = figures.get("page_lag_s")
        if lag is not None and figures["browser_cpu"]:
            measured = figures["pages_measured"]
            print(f"  slowest page's lag (localStorage round trip; {measured} "
                  f"page{'' if measured == 1 else 's'} measured) median {lag['p50']:.2f} s, max "
                  f"{lag['max']:.2f} s; scene and charts paced to {figures['paced_hz']:.0f} Hz "
                  "(median)")


def run(args: argparse.Namespace) -> int:
    """Run the phases and print their figures."""
    if not args.duration >= 1.0:
        raise UserError(f"--duration: at least 1 s, got {args.duration!r}")
    with checks.as_error(UserError):
        checks.whole_number("--pages", args.pages, 1, MAX_PAGES)
    if args.pages != 1 and not args.browser:
        raise UserError(f"--pages {args.pages}: pages are opened only with --browser")
    request = LoopRequest(name=f"bench-dashboard-{os.getpid()}", params=params_from_args(args),
                          rig=None if args.rig is None else Path(args.rig))
    link = start(request, "sim" if args.rig is None else "can")
    try:
        if args.rig is None:
            link.apply(link.tunables.tunables.replace(sensor_bias=BIAS))
        else:
            link.command("arm")
        time.sleep(1.0)
        phases = _phases(args, link)
    finally:
        stop_owned(link)
    _print(phases)
    if args.json:
        write_json(args.json, phases)
    return 0
