"""``rwp-twin can-check --rig FILE``: list what is on the bus, without moving anything.

Opens the rig's bus, listens (sends no frame at all), and prints every node
heard with its state, errors, message rates and last encoder reading, then
what does not match the rig file. Exit status 0 when the rig looks ready, 1
when something is missing or wrong, 2 for a bad rig file or bus.
"""

from __future__ import annotations

import argparse

from rwp_twin.can.canopen.dictionary import state_name
from rwp_twin.can.inventory import Inventory, check_rig
from rwp_twin.can.registry import protocol_for
from rwp_twin.can.rig import Rig, load_rig
from rwp_twin.can.transport import close_bus, open_bus
from rwp_twin.commands import options
from rwp_twin.commands.common import write_json
from rwp_twin.shipped import rig_names_text

MAX_LISTEN = 3600.0
"""Longest --duration a check listens for [s]."""


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add the ``can-check`` sub-command."""
    parser = subparsers.add_parser(
        "can-check", help="list the nodes on a rig's CAN bus without moving anything"
    )
    options.add_rig(parser, "rig file (hardware/*.toml) or a shipped rig's name "
                    f"({rig_names_text()})", required=True)
    options.add_duration(parser, default=1.0, help="how long to listen (default 1)",
                         high=MAX_LISTEN)
    options.add_json(parser, help="also write the listing as JSON")
    parser.set_defaults(func=run)


def _role(rig: Rig, node: int) -> str:
    if node == rig.wheel.node:
        return " (wheel)"
    if node == rig.pendulum.node:
        return " (pendulum)"
    return " (not in the rig file)"


def _statusword(answers: dict[str, int]) -> str:
    word = answers.get("statusword")
    return "" if word is None else f", {state_name(word)} (0x{word:04X})"


def _print(rig: Rig, inventory: Inventory) -> None:
    frames = inventory.counters
    print(
        f"bus {rig.bus.describe()}: listened {inventory.duration:g} s, "
        f"{frames['decoded']} feedback frames"
    )
    protocol = protocol_for(rig)
    for node, report in sorted(inventory.nodes.items()):
        rates = ", ".join(
            f"{kind} {report.rate(kind, inventory.duration):.1f} Hz"
            for kind in sorted(report.counts)
        )
        status = report.status
        state = (
            f"{status.state_name}, errors {protocol.describe_errors(status.errors) or 'none'}"
            if status
            else "no heartbeat"
        )
        if report.nmt is not None:
            state = f"NMT {report.nmt}" + (
                f", {status.state_name}" if status else _statusword(report.answers)
            )
        line = f"  node {node}{_role(rig, node)}: {state}; {rates}"
        if report.encoder:
            # + 0.0 turns the −0.0 of a sign-flipped zero into 0.0 for printing.
            line += (
                f"; position {report.encoder.position + 0.0:+.4f} rad, "
                f"velocity {report.encoder.velocity + 0.0:+.3f} rad/s"
            )
        print(line)
        if report.identity:
            print(
                "    identity 0x1018: "
                + ", ".join(f"{k} 0x{v:08X}" for k, v in report.identity.items())
            )
        for emcy in report.emergencies:
            print(f"    EMCY {emcy.name} (error register 0x{emcy.register:02X})")
    boards = inventory.accelerometers
    if boards is not None:
        last = ", ".join(f"{v:+.3f}" for v in boards.readings or ())
        print(f"  accelerometers frame 0x{boards.node:X}: samples "
              f"{boards.rate('samples', inventory.duration):.1f} Hz; last A x, A y, B x, B y "
              f"{last} g")
    for kind in ("ignored", "malformed"):
        if frames[kind]:
            detail = ", ".join(f"{k} {v}" for k, v in sorted(frames[kind].items()))
            print(f"  {kind}: {detail}")
    if inventory.problems:
        print("problems:")
        for problem in inventory.problems:
            print(f"  - {problem}")
    else:
        print("ok: every node of the rig file is there, error-free, at its configured rates")




def run(args: argparse.Namespace) -> int:
    """Listen, print, and return 0 if the rig looks ready, 1 otherwise."""
    rig = load_rig(args.rig)
    bus = open_bus(rig.bus)
    try:
        inventory = check_rig(rig, args.duration, bus)
    finally:
        close_bus(bus)
    _print(rig, inventory)
    if args.json:
        write_json(args.json, inventory.as_dict(protocol_for(rig)))
    return 1 if inventory.problems else 0
