"""``rwp-twin serve``: the dashboard in a browser, on a loop it starts or finds running."""

from __future__ import annotations

import argparse
import signal
import threading
from pathlib import Path

from rwp_twin.commands import options
from rwp_twin.commands.common import add_params_options, params_from_args
from rwp_twin.errors import UserError
from rwp_twin.runtime.lifetime import PARENT_GRACE
from rwp_twin.shipped import rig_names_text

DEFAULT_PRESET = "rig"
"""Parameter set of a simulated loop the dashboard starts when none is named."""


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add the ``serve`` sub-command."""
    parser = subparsers.add_parser(
        "serve",
        help="open the dashboard (3D twin, live tuning and plots) on a loop",
        description="Start the viser dashboard. It attaches to the loop running under --name, "
        "or starts one (simulated plant unless --backend can). Ctrl-C stops a loop it "
        "started (unless --keep-loop). If the dashboard is killed, a loop it started carries "
        "on under its supervisor so that a restarted dashboard re-attaches, and ends (a rig "
        "disarmed first) once no client has attached for --loop-grace seconds.",
    )
    add = parser.add_argument
    options.add_backend(parser, default=None,
                        help="plant to start: sim (default) or can; with a loop already "
                        "running, must match it")
    options.add_rig(parser, "rig file for the CAN backend (hardware/*.toml) or a shipped rig's "
                    f"name ({rig_names_text()}); alone it selects --backend can")
    # The rig that exists: its 5 A clamp holds about 0.14 rad of tilt, the design study's
    # only 0.048 rad (a bias of a fifth of the slider's range topples that one).
    add_params_options(parser, default=DEFAULT_PRESET)
    add("--host", default="127.0.0.1",
        help="address to listen on (default 127.0.0.1: this machine only)")
    add("--port", type=int, default=8080, help="port (default 8080; the next free one if busy)")
    options.add_loop_name(parser, "default", "loop name to attach to or start (default 'default')")
    options.add_loop_rate(parser, help="rate of a loop it starts, 100–2000 Hz (default 1000)")
    add("--record", metavar="PATH", type=Path, help="record a loop it starts into PATH")
    add("--recordings", metavar="DIR", type=Path, default=Path("recordings"),
        help="folder whose recordings the Replay tab lists (default ./recordings)")
    add("--keep-loop", action="store_true",
        help="leave a loop it started running on exit, and after the dashboard dies")
    add("--loop-grace", type=float, default=PARENT_GRACE, metavar="SECONDS",
        help="how long a loop it started outlives a killed dashboard with no client attached "
             f"(default {PARENT_GRACE:g})")
    options.add_pendulum_sensor(
        parser, help="what a loop it starts measures the pendulum with at first: the encoder, "
        "or the two accelerometers through the model-based observer (the Sensors folder "
        "switches it; docs/accelerometers.md; default encoder)")
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Serve until Ctrl-C or SIGTERM."""
    from rwp_twin.dashboard.address import check_listen_host

    check_listen_host(args.host)  # first: quickly, and before a loop is started for nothing
    from rwp_twin.dashboard.app import serve  # viser loads only for this command
    from rwp_twin.dashboard.launch import LoopRequest

    if not 0 <= args.port <= 65535:
        raise UserError(f"--port: must be 0–65535, got {args.port}")
    if not 0.0 <= args.loop_grace <= 86400.0:
        raise UserError(f"--loop-grace: must be 0–86400 s, got {args.loop_grace!r}")
    # A rig file alone means the rig; with --backend sim it is what the Plant folder's
    # backend switch will drive.
    backend = "can" if args.rig is not None and args.backend is None else args.backend
    request = LoopRequest(name=args.name, backend=backend, params=params_from_args(args),
                          rig=None if args.rig is None else Path(args.rig),
                          record=args.record, rate=args.rate,
                          keep_loop=args.keep_loop, loop_grace=args.loop_grace,
                          pendulum_sensor=args.pendulum_sensor)
    stop = threading.Event()
    serving = threading.Event()

    def on_signal(signum: int, frame: object) -> None:
        # Until the dashboard serves, nothing waits on `stop`: unwind instead (serve()
        # stops a loop it already started on the way out).
        if not serving.is_set():
            raise SystemExit(128 + signum)
        stop.set()

    for signum in (signal.SIGINT, signal.SIGTERM):
        signal.signal(signum, on_signal)
    return serve(request, host=args.host, port=args.port, keep_loop=args.keep_loop,
                 recordings=args.recordings, stop=stop, ready=lambda _: serving.set())
