"""``rwp-twin emulate``: serve an emulated rig on a CAN bus until stopped.

With no options it serves the shipped rig ``emulated-odrive`` (the file
hardware/emulated-odrive.toml) on udp_multicast; ``--rig FILE`` (or a shipped
rig's name) serves another rig file's nodes, signs, offsets and rates (a
CANopen, moteus or MIT-mode rig file: that family's emulated drives, through
:mod:`rwp_twin.can.registry`),
and the individual options override either.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import signal
import sys
import threading
from typing import Any

from rwp_twin import checks
from rwp_twin.can.emulator_core import FaultPlan, run_emulator
from rwp_twin.can.odrive.emulator import DEFAULT_BUS, EmulatorConfig, OdriveEmulator
from rwp_twin.can.registry import emulator_for
from rwp_twin.can.rig import Rig, load_rig
from rwp_twin.can.transport import BusConfig, close_bus, open_bus
from rwp_twin.commands import options
from rwp_twin.commands.common import dumps_json, write_json
from rwp_twin.errors import UserError
from rwp_twin.params import PRESETS, Params, preset, resolve
from rwp_twin.runtime.scheduler import gc_paused, request_realtime
from rwp_twin.shipped import rig_names_text

DEFAULT_RT_PRIORITY = 40
"""SCHED_FIFO priority the emulator asks for: below the loop's own default (50)."""

# option dest → EmulatorConfig field
_CONFIG_OPTIONS = {
    "node": "wheel_node",
    "pendulum_node": "pendulum_node",
    "watchdog": "watchdog_timeout",
    "encoder_period": "encoder_period",
    "heartbeat_period": "heartbeat_period",
    "torques_period": "torques_period",
    "errors_period": "errors_period",
    "theta0": "theta0",
}
_FAULT_OPTIONS = (
    "drop",
    "latency",
    "freeze_after",
    "silent_after",
    "error_after",
    "error_bits",
    "garbage_rate",
    "garbage_count",
    "kick_after",
    "kick_impulse",
)


def _hex_int(text: str) -> int:
    try:
        return int(text, 0)
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"expected an integer such as 0x20, got {text!r}"
        ) from None


def _add_bus_options(parser: argparse.ArgumentParser) -> None:
    group = parser.add_argument_group("bus (default: hardware/emulated-odrive.toml's)")
    options.add_rig(group, "serve this rig file's (or shipped rig's) nodes, signs and rates; "
                    f"shipped: {rig_names_text()}")
    group.add_argument(
        "--interface", help=f"python-can interface (default {DEFAULT_BUS.interface})"
    )
    group.add_argument("--channel", help=f"channel (default {DEFAULT_BUS.channel})")
    group.add_argument("--port", type=int, help="udp_multicast port (default 43113)")
    group.add_argument("--bitrate", type=int, help="bit rate of a physical bus [bit/s]")


def _add_drive_options(parser: argparse.ArgumentParser) -> None:
    group = parser.add_argument_group("drives")
    group.add_argument("--node", type=int, metavar="N", help="wheel axis node id (default 0)")
    group.add_argument(
        "--pendulum-node", type=int, metavar="M", help="pendulum encoder node id (default 1)"
    )
    group.add_argument("--watchdog", type=float, metavar="S", help="watchdog timeout, 0 = off")
    for name in ("encoder", "heartbeat", "torques", "errors"):
        group.add_argument(
            f"--{name}-period", type=float, metavar="S", help=f"{name} message period, 0 = off"
        )
    options.add_theta0(group, default=None, help="where the pendulum is held before arming")
    group.add_argument(
        "--let-fall", action="store_true", help="let the pendulum fall when the axis disarms"
    )
    group.add_argument(
        "--firmware", metavar="DIR",
        help="run an exported controller (rwp-twin export c --out DIR) inside the rig on "
        "its own clock: the rig balances itself and the host only watches",
    )
    options.add_seed(group, default=None, help="random seed (sensor noise, drops, garbage)",
                     high=options.MAX_SEED)


def _add_fault_options(parser: argparse.ArgumentParser) -> None:
    group = parser.add_argument_group("faults (times count from the first closed loop)")
    group.add_argument(
        "--drop", type=float, metavar="FRACTION", help="drop this fraction of frames"
    )
    group.add_argument("--latency", type=float, metavar="S", help="delay every frame sent")
    group.add_argument("--freeze-after", type=float, metavar="S", help="freeze encoder values")
    group.add_argument("--silent-after", type=float, metavar="S", help="stop sending anything")
    group.add_argument("--error-after", type=float, metavar="S", help="raise an axis error")
    group.add_argument(
        "--kick-after", type=float, metavar="S",
        help="tap the pendulum once, S seconds after the drive is first enabled",
    )
    group.add_argument(
        "--kick-impulse", type=float, default=0.01, metavar="NMS",
        help="angular impulse of that tap [N·m·s] (default 0.01)",
    )
    group.add_argument(
        "--error-bits",
        type=_hex_int,
        metavar="BITS",
        help="error to raise (default 0x20 DRV_FAULT)",
    )
    group.add_argument("--garbage-rate", type=float, metavar="HZ", help="malformed frames per s")
    group.add_argument("--garbage-count", type=int, metavar="N", help="stop after N malformed")


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add the ``emulate`` sub-command."""
    parser = subparsers.add_parser(
        "emulate",
        help="serve an emulated ODrive, CANopen, moteus or MIT-mode rig (simulated plant) on "
        "a CAN bus",
    )
    plant = parser.add_mutually_exclusive_group()
    plant.add_argument(
        "--preset", choices=sorted(PRESETS), help="plant parameters (default: the rig's, else rig)"
    )
    plant.add_argument("--params", metavar="FILE", help="plant parameter file (TOML)")
    _add_bus_options(parser)
    _add_drive_options(parser)
    _add_fault_options(parser)
    options.add_duration(parser, default=None, help="stop after S seconds")
    options.add_rt_priority(parser, default=DEFAULT_RT_PRIORITY)
    options.add_json(parser, help="write the summary as JSON")
    parser.set_defaults(func=run)


def _bus(args: argparse.Namespace, base: BusConfig) -> BusConfig:
    options = dict(base.options)
    if args.port is not None:
        options["port"] = args.port
    return dataclasses.replace(
        base,
        interface=args.interface or base.interface,
        channel=args.channel if args.channel is not None else base.channel,
        bitrate=args.bitrate if args.bitrate is not None else base.bitrate,
        options=options,
    )


MIN_PERIOD, MAX_PERIOD = 1e-4, 10.0
"""Cyclic message periods accepted [s] besides 0 (off): up to 10 kHz, down to one in 10 s."""
MAX_LATENCY = 1.0
"""Longest injected delay of every frame [s]: longer than any watchdog or stale cut-off a rig
file takes (1 s), it is the same as silence (``--silent-after``)."""
MAX_GARBAGE_RATE = 10_000.0
"""Most malformed frames per second [1/s]: a 1 Mbit/s bus carries at most ~8 000 frames/s."""
MAX_KICK_SPEED_FACTOR = 4.0
"""A tap may change the pendulum's speed by at most this many √a1 [rad/s]: twice the speed
the free pendulum reaches falling from the top (2√a1), a hard knock but still a tap."""
BITRATES = (10_000, 1_000_000)
"""Classic CAN bit rates [bit/s], as a rig file's ``[bus] bitrate``."""


def _check(args: argparse.Namespace) -> None:
    """Option values the emulator's dataclasses would take as given (NaN, negative, …)."""
    with checks.as_error(UserError):
        for name in ("encoder", "heartbeat", "torques", "errors"):
            value = getattr(args, f"{name}_period")
            if value is not None and checks.non_negative(f"--{name}-period", value) != 0.0:
                checks.in_range(f"--{name}-period", value, MIN_PERIOD, MAX_PERIOD, "s")
        if args.watchdog is not None:
            checks.non_negative("--watchdog", args.watchdog, MAX_PERIOD, "s")
        if args.port is not None:
            checks.whole_number("--port", args.port, 1, 65535)
        if args.drop is not None:  # a fraction of the frames
            checks.in_range("--drop", args.drop, 0.0, 1.0)
        if args.latency is not None:
            checks.non_negative("--latency", args.latency, MAX_LATENCY, "s")
        if args.garbage_rate is not None:
            checks.non_negative("--garbage-rate", args.garbage_rate, MAX_GARBAGE_RATE, "1/s")
        if args.error_bits is not None:  # ODrive's axis error is a u32; 0 would raise nothing
            checks.whole_number("--error-bits", args.error_bits, 1, 0xFFFF_FFFF)
        if args.bitrate is not None:
            checks.whole_number("--bitrate", args.bitrate, *BITRATES)


def _check_kick(impulse: float, params: Params) -> None:
    """The tap's impulse [N·m·s] against the plant it hits: at most
    :data:`MAX_KICK_SPEED_FACTOR`·√a1 of pendulum speed (J·Δθ̇ = impulse)."""
    high = MAX_KICK_SPEED_FACTOR * math.sqrt(params.a1) * params.J
    with checks.as_error(UserError):
        checks.in_range("--kick-impulse", impulse, -high, high, "N·m·s")


def _setup(
    args: argparse.Namespace,
) -> tuple[Params, EmulatorConfig, FaultPlan, BusConfig, Rig | None, dict[str, Any]]:
    _check(args)
    overrides: dict[str, Any] = {
        field: getattr(args, dest)
        for dest, field in _CONFIG_OPTIONS.items()
        if getattr(args, dest) is not None
    }
    if args.let_fall:
        overrides["hold_when_idle"] = False
    rig = None
    if args.rig:
        rig = load_rig(args.rig)
        config = EmulatorConfig.from_rig(rig, **overrides)
        params, bus = rig.params, _bus(args, rig.bus)
    else:
        config = EmulatorConfig(**overrides)
        params, bus = preset("rig"), _bus(args, DEFAULT_BUS)
    if args.preset or args.params:
        params = resolve(args.preset, args.params)
    _check_kick(args.kick_impulse, params)
    faults = {
        name: getattr(args, name) for name in _FAULT_OPTIONS if getattr(args, name) is not None
    }
    try:
        return params, config, FaultPlan(**faults), bus, rig, overrides
    except ValueError as exc:
        raise UserError(str(exc)) from None


def run(args: argparse.Namespace) -> int:
    """Serve until ``--duration``, Ctrl-C or SIGTERM; print the summary."""
    params, config, faults, bus_config, rig, overrides = _setup(args)
    firmware = None
    if args.firmware is not None:
        from rwp_twin.export.loop import FirmwareStep, controller_folder

        firmware = FirmwareStep(controller_folder(f"c:{args.firmware}", "--firmware"))
    try:
        if rig is not None and rig.protocol != "odrive":
            emulator: Any = emulator_for(
                dataclasses.replace(rig, params=params), faults, args.seed, **overrides
            )
        else:
            emulator = OdriveEmulator(params, config, faults, rng_seed=args.seed)
    except ValueError as exc:
        raise UserError(str(exc)) from None
    emulator.firmware = firmware
    bus = open_bus(bus_config)
    stop = threading.Event()
    previous = signal.signal(signal.SIGTERM, lambda *_: stop.set())
    realtime = request_realtime(args.rt_priority)
    what = (
        emulator.describe()
        if hasattr(emulator, "describe")
        else f"ODrive node {config.wheel_node} (wheel) and node {config.pendulum_node} "
        f"(pendulum encoder)"
    )
    print(
        f"emulate: {what} on {bus_config.describe()}; watchdog {config.watchdog_timeout:g} s; "
        f"{realtime.message}",
        file=sys.stderr,
        flush=True,
    )
    try:
        with gc_paused():
            summary = run_emulator(emulator, bus, duration=args.duration, stop=stop)
    except KeyboardInterrupt:
        summary = emulator.summary()
    finally:
        signal.signal(signal.SIGTERM, previous)
        close_bus(bus)
    summary["realtime"] = realtime.message
    if firmware is not None:
        summary["firmware"] = firmware.summary()
    if args.json:
        write_json(args.json, summary)
    print(dumps_json(summary))
    return 0
