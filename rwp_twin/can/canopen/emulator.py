"""Emulated CANopen nodes with the simulated plant behind them, on the canopen package's LocalNode.

Node ``wheel_node`` is the drive: a ``canopen.LocalNode`` on the project's
EDS (its SDO server, NMT slave and EMCY producer are the package's), plus
what the package does not have: the CiA 402 state machine on controlword
writes (:mod:`~rwp_twin.can.canopen.drive402`), SYNC-triggered and
event-timer TPDOs built from the mapping the host wrote, RPDOs applied to
the object dictionary (at the next SYNC for cyclic synchronous torque), the
producer heartbeat, and the consumer heartbeat on the twin (0x1016:01):
when the twin's heartbeat stops for longer than that time, the drive
faults (zero torque) and sends EMCY 0x8130. Set-points are limited by the
drive's own limits (0x6072/0x6073 for CST; 0x6410:01 for Current Mode).
Node ``pendulum_node`` is a CiA 406 encoder (its own LocalNode), unless the
rig puts the pendulum on the drive's auxiliary input.

The plant, the operator's hold, the fault injection and the serving loop are
the ones the ODrive emulator has too (:mod:`rwp_twin.can.emulator_core`);
"powered" here means the CiA 402 state machine has torque on. Pure logic on
explicit times: frames in through :meth:`handle`, time through :meth:`update`,
frames out through :meth:`pop_due`; :func:`rwp_twin.can.emulator_core.run_emulator`
serves it on a bus. The package's network object is given an outbox instead of
a bus, so every frame the LocalNodes send passes the fault injection (drop,
latency, silence) like the emulator's own.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, ClassVar

import can
import canopen
from canopen.nmt import NMT_STATES
from canopen.objectdictionary import ObjectDictionary
from canopen.sdo.exceptions import SdoAbortedError

from rwp_twin.can.canopen.dictionary import (
    HEARTBEAT_BASE,
    MODE_CYCLIC_SYNCHRONOUS_TORQUE,
    MODE_EPOS2_CURRENT,
    MODE_PROFILE_TORQUE,
    NMT_ID,
    SDO_RX_BASE,
    SYNC_ID,
    emcy_name,
    object_dictionary,
)
from rwp_twin.can.canopen.drive402 import Cia402Drive
from rwp_twin.can.canopen.garbage import CanopenGarbage
from rwp_twin.can.canopen.heartbeat import consumer_fields, consumer_heartbeat
from rwp_twin.can.canopen.layout import DUMMY_UNSIGNED16, EVENT_DRIVEN, Entry, variable
from rwp_twin.can.emulator_core import Cyclic, EmulatedRig, EmulatorCore, FaultPlan
from rwp_twin.can.rig import Rig

TAU = 2.0 * math.pi
RPM = TAU / 60.0
HEARTBEAT_TIMEOUT_EMCY = 0x8130
INJECTED_FAULT_EMCY = 0xFF01
"""EMCY code of ``--error-after`` on a CANopen drive (device specific)."""
_OPERATIONAL = 5


@dataclass(frozen=True)
class CanopenEmulatorConfig(EmulatedRig):
    """How the emulated nodes are set up; :meth:`from_rig` fills it from a rig file.

    The shared fields are :class:`~rwp_twin.can.emulator_core.EmulatedRig`'s, with
    CANopen's defaults for the nodes; ``watchdog_timeout`` is the consumer heartbeat
    time on the host [s] the drive starts with (0 = off; the host may rewrite
    0x1016:01), ``encoder_period`` the event timer of event-driven TPDOs,
    ``heartbeat_period`` the producer heartbeat 0x1017 the nodes start with.
    """

    family: ClassVar[str] = "CANopen"

    wheel_node: int = 1
    pendulum_node: int = 2
    protocol: str = "cia402"
    pendulum_source: str = "cia406"
    auxiliary_object: int = 0x2500
    wheel_counts: int = 4096
    pendulum_counts: int = 10000
    rated_current: float = 5.0
    """0x6075 [A]."""
    host_node: int = 127

    @classmethod
    def own_values(cls, rig: Rig) -> dict[str, Any]:
        """Protocol, pendulum source, counts, rated current, host node; no consumer
        heartbeat without the twin's heartbeat."""
        w, p = rig.wheel, rig.pendulum
        return {
            "protocol": rig.protocol,
            "pendulum_source": p.source,
            "auxiliary_object": p.object,
            "wheel_counts": w.counts_per_rev,
            "pendulum_counts": p.counts_per_rev,
            "rated_current": w.current_limit,
            "host_node": rig.canopen.host_node,
            "watchdog_timeout": w.watchdog_timeout if rig.canopen.host_heartbeat_period else 0,
        }


class _NoTask:
    """What the package's periodic sends get: the emulator makes its heartbeats itself."""

    def stop(self) -> None:
        pass

    def update(self, data: bytes) -> None:
        pass


class _OutboxNetwork(canopen.Network):
    """A canopen Network whose frames go to the emulator's outbox instead of a bus."""

    def __init__(self, emulator: CanopenEmulator) -> None:
        super().__init__(None)
        self._emulator = emulator

    def send_message(self, can_id: int, data: bytes, remote: bool = False) -> None:
        message = can.Message(
            arbitration_id=can_id, data=bytes(data), is_extended_id=False, is_remote_frame=remote
        )
        self._emulator.emit(message)

    def send_periodic(self, *args: Any, **kwargs: Any) -> _NoTask:  # type: ignore[override]
        return _NoTask()


class _Node:
    """One LocalNode and the emulator's bookkeeping around it."""

    def __init__(self, network: _OutboxNetwork, node_id: int, od: ObjectDictionary) -> None:
        self.local = canopen.LocalNode(node_id, od)
        network.add_node(self.local)
        self.id = node_id
        self.od = od
        self.local.nmt._state = 127  # PRE-OPERATIONAL after the boot-up the emulator sends
        self.heartbeat = Cyclic(0.0)
        self.event_timers: dict[int, Cyclic] = {}
        self.emergencies: list[str] = []
        # Decoding through the object dictionary costs microseconds per object: values and
        # the TPDO mapping are cached, and a write through the SDO server or an RPDO drops
        # what it changes (the callback runs before the package stores the new bytes).
        self._values: dict[tuple[int, int], int] = {}
        self._tpdos: list[tuple[int, int, list[Entry], int]] | None = None
        self.local.add_write_callback(self._forget)

    def _forget(self, index: int, subindex: int, od: Any, data: bytes) -> None:
        self._values.pop((index, subindex), None)
        if 0x1400 <= index <= 0x1BFF:
            self._values.clear()
            self._tpdos = None

    @property
    def operational(self) -> bool:
        return self.local.nmt._state == _OPERATIONAL

    def get(self, index: int, subindex: int = 0) -> int:
        key = (index, subindex)
        value = self._values.get(key)
        if value is None:
            var = variable(self.od, Entry(index, subindex, 0))
            value = self._values[key] = int(var.decode_raw(self.local.get_data(index, subindex)))
        return value

    def store(self, index: int, subindex: int, value: int) -> None:
        """Set an object the node itself produces (no write callbacks, no access check)."""
        var = variable(self.od, Entry(index, subindex, 0))
        self.local.data_store.setdefault(index, {})[subindex] = var.encode_raw(int(value))
        self._values[(index, subindex)] = int(value)

    def tpdos(self) -> list[tuple[int, int, list[Entry], int]]:
        """(number, cob_id, entries, transmission) of the enabled TPDOs, as mapped now."""
        if self._tpdos is None:
            self._tpdos = self._read_tpdos()
        return self._tpdos

    def _read_tpdos(self) -> list[tuple[int, int, list[Entry], int]]:
        out = []
        for number in range(1, 5):
            comm, mapping = 0x1800 + number - 1, 0x1A00 + number - 1
            if comm not in self.od or mapping not in self.od:
                continue
            cob = self.get(comm, 1)
            if cob & 0x8000_0000:
                continue
            count = self.get(mapping, 0)
            entries = [Entry.from_mapping(self.get(mapping, i + 1)) for i in range(count)]
            out.append((number, cob & 0x7FF, entries, self.get(comm, 2)))
        return out

    def payload(self, entries: list[Entry]) -> bytes:
        data = bytearray()
        store = self.local.data_store
        for entry in entries:
            if entry.index == DUMMY_UNSIGNED16:
                data += bytes(entry.bits // 8)
                continue
            raw = store.get(entry.index, {}).get(entry.subindex)
            data += raw if raw is not None else self.local.get_data(entry.index, entry.subindex)
        return bytes(data)


class CanopenEmulator(EmulatorCore):
    """An emulated CANopen drive (and encoder) and the plant they sit on, on explicit times.

    Made as every family's emulator is (:class:`~rwp_twin.can.emulator_core.EmulatorCore`).
    """

    config_type = CanopenEmulatorConfig
    config: CanopenEmulatorConfig

    def set_up(self, rng_seed: int | None) -> None:
        """The LocalNodes on their object dictionaries, the CiA 402 state machine and the
        garbage (the core's ``__init__`` calls it)."""
        cfg = self.config
        self.csp = cfg.protocol == "cia402"
        auxiliary = cfg.pendulum_source == "auxiliary"
        if auxiliary == (cfg.wheel_node != cfg.pendulum_node):
            raise ValueError(
                "the pendulum encoder needs a node of its own, or the wheel's with source "
                "'auxiliary'"
            )
        self._now = 0.0
        self.network = _OutboxNetwork(self)
        self.drive_node = _Node(
            self.network, cfg.wheel_node, object_dictionary(cfg.protocol, None, cfg.wheel_node)
        )
        self.encoder_node = None
        if not auxiliary:
            self.encoder_node = _Node(
                self.network,
                cfg.pendulum_node,
                object_dictionary("cia406", None, cfg.pendulum_node),
            )
        modes = (
            {MODE_PROFILE_TORQUE, MODE_CYCLIC_SYNCHRONOUS_TORQUE}
            if self.csp
            else {MODE_EPOS2_CURRENT}
        )
        self.drive = Cia402Drive(frozenset(modes))
        self._configure()
        self._garbage = CanopenGarbage(cfg, seed=rng_seed)
        self._reading: tuple[float, dict[str, int]] | None = None
        self._latched_setpoint = 0
        self._host_heard: float | None = None
        self._consumer_tripped = False

    # --- set-up ---------------------------------------------------------------------

    def _configure(self) -> None:
        cfg, node = self.config, self.drive_node
        period_ms = round(cfg.heartbeat_period * 1e3)
        for each in self._nodes():
            each.store(0x1017, 0, period_ms)
            each.heartbeat.period = cfg.heartbeat_period
        node.store(0x1016, 1, consumer_heartbeat(cfg.host_node, cfg.watchdog_timeout))
        if self.csp:
            node.store(0x6075, 0, round(cfg.rated_current * 1e3))
            node.store(0x6076, 0, round(cfg.torque_constant * cfg.rated_current * 1e3))
        else:
            node.store(0x6410, 1, round(cfg.rated_current * 1e3))
        node.store(0x6041, 0, self.drive.statusword)
        event_ms = max(round(cfg.encoder_period * 1e3), 1)
        for each in self._nodes():
            for number, _, _, transmission in each.tpdos():
                if transmission == EVENT_DRIVEN:
                    each.store(0x1800 + number - 1, 5, event_ms)
        node.local.add_write_callback(self._on_drive_write)
        for each in self._nodes():
            each.local.add_write_callback(self._on_heartbeat_write(each))

    def _nodes(self) -> list[_Node]:
        return [self.drive_node] + ([self.encoder_node] if self.encoder_node else [])

    def describe(self) -> str:
        """One line for ``rwp-twin emulate``'s start message."""
        cfg = self.config
        kind = "CiA 402 drive (CST)" if self.csp else "EPOS2-style drive (Current Mode)"
        pendulum = (
            f"CiA 406 encoder node {cfg.pendulum_node}"
            if self.encoder_node
            else f"pendulum on the drive's auxiliary input 0x{cfg.auxiliary_object:04X}"
        )
        return f"CANopen {kind} node {cfg.wheel_node} and {pendulum}"

    def _on_heartbeat_write(self, node: _Node) -> Any:
        def on_write(index: int, subindex: int, od: Any, data: bytes) -> None:
            if index == 0x1017:
                node.heartbeat.period = int.from_bytes(data[:2], "little") / 1e3
                node.heartbeat.due = self._now

        return on_write

    def _on_drive_write(self, index: int, subindex: int, od: Any, data: bytes) -> None:
        value = int(od.decode_raw(data))
        if index == 0x6060:
            if not self.drive.accepts_mode(value):
                raise SdoAbortedError(0x06090030)  # value range of parameter exceeded
            self.drive.mode = value
            self.drive_node.store(0x6061, 0, value)
        elif index == 0x6040:
            was_on = self.drive.torque_on
            self.drive.control(value)
            self.drive_node.store(0x6041, 0, self.drive.statusword)
            if self.drive.torque_on and not was_on:
                self._enabled(self._now)
        elif index == 0x1016 and subindex == 1:
            self._host_heard = None
            self._consumer_tripped = False

    def _enabled(self, now: float) -> None:
        self._latched_setpoint = 0
        self.mark_enabled(now)

    # --- time -----------------------------------------------------------------------

    def start(self, now: float) -> None:
        """Begin at ``now`` [s]: boot-up messages, then heartbeats on their periods."""
        self._now = now
        super().start(now)
        for node in self._nodes():
            self.emit(
                can.Message(
                    arbitration_id=HEARTBEAT_BASE + node.id, data=b"\0", is_extended_id=False
                )
            )
            node.heartbeat.due = now
            for number, _, _, _ in node.tpdos():
                node.event_timers[number] = Cyclic(0.0, due=now)

    def next_wakeup(self) -> float:
        """The earliest time anything is due [s]."""
        times = [self.next_frame_due(), self.firmware_due()]
        for node in self._nodes():
            if node.heartbeat.period > 0:
                times.append(node.heartbeat.due)
            times += [t.due for t in node.event_timers.values() if t.period > 0]
        deadline = self._consumer_deadline()
        if deadline is not None:
            times.append(deadline)
        return min(times)

    def _consumer_deadline(self) -> float | None:
        node, ms = consumer_fields(self.drive_node.get(0x1016, 1))
        if not ms or not node or self._host_heard is None or self._consumer_tripped:
            return None
        return self._host_heard + ms / 1e3

    # --- physics --------------------------------------------------------------------

    def powered(self) -> bool:
        """Whether the CiA 402 state machine has torque on."""
        return bool(self.drive.torque_on)

    def motor_current(self) -> float:
        """The current the drive makes now [A], twin direction."""
        return self.config.wheel_sign * self._drive_current()

    def _drive_current(self) -> float:
        """The current the drive makes now [A], drive direction, within its limits."""
        node, drive = self.drive_node, self.drive
        if not drive.torque_on or not node.operational:
            return 0.0
        if self.csp:
            if drive.mode != MODE_CYCLIC_SYNCHRONOUS_TORQUE:
                return 0.0
            per_mille = self._torque_demand()
            torque = per_mille * node.get(0x6076) / 1e6
            return torque / self.config.torque_constant
        if drive.mode != MODE_EPOS2_CURRENT:
            return 0.0
        limit = node.get(0x6410, 1)
        return max(-limit, min(limit, node.get(0x2030))) / 1e3

    def _torque_demand(self) -> int:
        """The latched target torque [‰ of rated], limited by 0x6072 and by 0x6073's current."""
        node = self.drive_node
        limit = node.get(0x6072)
        rated_torque, rated_current = node.get(0x6076), node.get(0x6075)
        if rated_torque > 0:
            current_limit = node.get(0x6073) * rated_current / 1000.0  # mA
            torque_limit = current_limit * self.config.torque_constant / rated_torque * 1000.0
            limit = min(limit, int(torque_limit))
        return max(-limit, min(limit, self._latched_setpoint))

    # --- frames in ------------------------------------------------------------------

    def handle(self, message: can.Message, now: float) -> None:
        """A frame seen on the bus at ``now`` [s]."""
        self._now = now
        self.advance_plant(now)
        counters = self.stats.received
        if message.is_error_frame or message.is_extended_id or message.is_fd:
            counters.malformed["not_classic"] += 1
            return
        if message.is_remote_frame:
            counters.ignored["remote_frame"] += 1
            return
        cob, data = message.arbitration_id, bytes(message.data)
        drive = self.drive_node
        if cob == SYNC_ID:
            counters.decoded += 1
            self._on_sync(now)
        elif cob == NMT_ID:
            counters.decoded += 1
            self._on_nmt(data, now)
        elif cob == HEARTBEAT_BASE + self.config.host_node:
            counters.decoded += 1
            # A real consumer watches the node 0x1016:01 names, whatever the host thinks.
            watched, _ = consumer_fields(drive.get(0x1016, 1))
            if len(data) == 1 and cob == HEARTBEAT_BASE + watched:
                self._host_heard = now
                self._consumer_tripped = False
        elif cob - SDO_RX_BASE in {n.id for n in self._nodes()} and cob >= SDO_RX_BASE:
            if len(data) != 8:
                counters.malformed["wrong_dlc"] += 1
                return
            counters.decoded += 1
            self.network.notify(cob, bytearray(data), now)
        elif cob == drive.get(0x1400, 1) & 0x7FF and not drive.get(0x1400, 1) & 0x8000_0000:
            self._on_rpdo(data, counters)
        else:
            counters.ignored["not_for_us"] += 1

    def _on_nmt(self, data: bytes, now: float) -> None:
        if len(data) != 2:
            self.stats.received.malformed["wrong_dlc"] += 1
            return
        command, target = data
        for node in self._nodes():
            if target not in (0, node.id):
                continue
            if command in (0x81, 0x82):  # reset node / communication: boot up again
                node.local.nmt._state = 0
                self.emit(
                    can.Message(
                        arbitration_id=HEARTBEAT_BASE + node.id, data=b"\0", is_extended_id=False
                    )
                )
                node.local.nmt._state = 127
                if command == 0x81 and node is self.drive_node:
                    self.drive.reset()
                    node.store(0x6041, 0, self.drive.statusword)
            else:
                node.local.nmt.on_command(NMT_ID, data, now)
        if not self.drive_node.operational and self.drive.torque_on:
            # NMT left OPERATIONAL under torque: a communication fault.
            self._fault(0x8100, now)

    def _on_rpdo(self, data: bytes, counters: Any) -> None:
        node = self.drive_node
        count = node.get(0x1600, 0)
        entries = [Entry.from_mapping(node.get(0x1600, i + 1)) for i in range(count)]
        if len(data) != sum(e.bits for e in entries) // 8:
            counters.malformed["wrong_dlc"] += 1
            return
        counters.decoded += 1
        if not node.operational:
            return
        offset = 0
        for entry in entries:
            width = entry.bits // 8
            if entry.index != DUMMY_UNSIGNED16:
                node.local.set_data(entry.index, entry.subindex, data[offset : offset + width])
            offset += width
        if not self.csp:
            self.advance_plant(self._now)

    def _on_sync(self, now: float) -> None:
        node = self.drive_node
        if self.csp:
            self._latched_setpoint = node.get(0x6071) if self.drive.torque_on else 0
        for each in self._nodes():
            if not each.operational:
                continue
            synchronous = [(cob, e) for _, cob, e, t in each.tpdos() if 1 <= t <= 240]
            if synchronous:
                self._refresh(each)
            for cob, entries in synchronous:
                self._emit_pdo(each, cob, entries)

    # --- frames out -----------------------------------------------------------------

    def update(self, now: float) -> None:
        """Advance to ``now`` [s]: physics, consumer heartbeat, faults, cyclic frames."""
        self._now = now
        self.advance_plant(now)
        self._check_consumer(now)
        self.apply_faults(now)
        for node in self._nodes():
            if node.heartbeat.period > 0 and node.heartbeat.fire(now):
                state = node.local.nmt._state
                self.emit(
                    can.Message(
                        arbitration_id=HEARTBEAT_BASE + node.id,
                        data=bytes([state]),
                        is_extended_id=False,
                    )
                )
            if not node.operational:
                continue
            refreshed = False
            for number, cob, entries, transmission in node.tpdos():
                if transmission < 254:
                    continue
                timer = node.event_timers.setdefault(number, Cyclic(0.0, due=now))
                timer.period = node.get(0x1800 + number - 1, 5) / 1e3
                if timer.fire(now):
                    if not refreshed:
                        self._refresh(node)
                        refreshed = True
                    self._emit_pdo(node, cob, entries)
        self.send_accelerometers(now)
        self.send_garbage(now)

    def _check_consumer(self, now: float) -> None:
        deadline = self._consumer_deadline()
        if deadline is None or now <= deadline:
            return
        self._consumer_tripped = True
        self.stats.watchdog_trips += 1
        self.stats.watchdog_overshoot.append(now - deadline)
        self._fault(HEARTBEAT_TIMEOUT_EMCY, now)

    def _fault(self, code: int, now: float) -> None:
        if self.drive.fault(code):
            node = self.drive_node
            node.store(0x603F, 0, code)
            node.store(0x1001, 0, 0x01 | (0x10 if code & 0xFF00 == 0x8100 else 0))
            node.store(0x6041, 0, self.drive.statusword)
            node.emergencies.append(emcy_name(code))
            node.local.emcy.send(code, node.get(0x1001))

    def raise_error(self, now: float) -> None:
        """``--error-after``: the drive faults with a device-specific EMCY."""
        self._fault(INJECTED_FAULT_EMCY, now)

    def encoder_snapshot(self) -> dict[str, int]:
        """The wheel's and the pendulum's counts and the wheel's speed now."""
        return self._encoder_values()

    def _encoder_values(self) -> dict[str, int]:
        cfg, x = self.config, self.plant.state
        y_theta, y_wheel = self.plant.measure()
        wheel = (cfg.wheel_sign * y_wheel + cfg.wheel_offset) / TAU * cfg.wheel_counts
        pendulum = (cfg.pendulum_sign * y_theta + cfg.pendulum_offset) / TAU * cfg.pendulum_counts
        return {
            "wheel": _int32(round(wheel)),
            "velocity": round(cfg.wheel_sign * x[2] / RPM),
            "pendulum": _int32(round(pendulum)),
        }

    def _refresh(self, node: _Node) -> None:
        """Write the plant's present readings into the objects the TPDOs carry."""
        if self._reading is None or self._reading[0] != self._now:
            self._reading = (self._now, self._encoder_values())
        values = self._frozen or self._reading[1]
        if node is self.encoder_node:
            node.store(0x6004, 0, values["pendulum"] & 0xFFFF_FFFF)
            return
        cfg = self.config
        node.store(0x6064, 0, values["wheel"])
        node.store(0x606C, 0, values["velocity"])
        node.store(0x6041, 0, self.drive.statusword)
        if self.encoder_node is None:
            node.store(cfg.auxiliary_object, 0, values["pendulum"])
        flowing = cfg.wheel_sign * self.last_current  # drive direction
        if self.csp:
            rated_torque = node.get(0x6076)
            demand = self._torque_demand() if self.drive.torque_on else 0
            if self.firmware is not None and rated_torque:
                # The rig's own loop asks for the torque, not the host's frames.
                demand = _int16(round(self.drive_target(0.0) * cfg.torque_constant * 1e6
                                      / rated_torque))  # fmt: skip
            node.store(0x6074, 0, demand)
            actual = flowing * cfg.torque_constant * 1e6 / rated_torque if rated_torque else 0
            node.store(0x6077, 0, _int16(round(actual)))
            rated_current = node.get(0x6075)
            node.store(0x6078, 0, _int16(round(flowing * 1e6 / rated_current)))
        else:
            node.store(0x6078, 0, _int16(round(flowing * 1e3)))

    def _emit_pdo(self, node: _Node, cob: int, entries: list[Entry]) -> None:
        self.emit(can.Message(arbitration_id=cob, data=node.payload(entries), is_extended_id=False))

    def emit(self, message: can.Message) -> None:
        """Queue a frame through the fault injection (the LocalNodes' frames come here too)."""
        self.queue(message, _kind(message.arbitration_id), self._now)

    # --- summary --------------------------------------------------------------------

    def summary(self) -> dict[str, Any]:
        """Plain data: frames, faults, the nodes' NMT and CiA 402 states, the plant."""
        nodes = {}
        for node in self._nodes():
            entry: dict[str, Any] = {
                "nmt": NMT_STATES.get(node.local.nmt._state, str(node.local.nmt._state)),
                "emergencies": list(node.emergencies),
            }
            if node is self.drive_node:
                entry.update(
                    state=self.drive.state.name,
                    statusword=self.drive.statusword,
                    mode=self.drive.mode,
                    error_code=self.drive.error_code,
                    transitions=list(self.drive.transitions),
                )
            nodes[str(node.id)] = entry
        return {
            "protocol": self.config.protocol,
            **self.common_summary(),
            "encoder_skipped": sum(
                t.skipped for n in self._nodes() for t in n.event_timers.values()
            ),
            "axes": nodes,
        }


def _int32(value: int) -> int:
    return (value + (1 << 31)) % (1 << 32) - (1 << 31)


def _int16(value: int) -> int:
    return max(-32768, min(32767, value))


def _kind(cob: int) -> str:
    function = cob & 0x780
    names = {0x080: "EMCY", 0x180: "TPDO1", 0x280: "TPDO2", 0x380: "TPDO3", 0x480: "TPDO4",
             0x580: "SDO", 0x700: "heartbeat"}  # fmt: skip
    return names.get(function, f"0x{cob:03x}")


def emulator_for_rig(
    rig: Rig, faults: FaultPlan | None = None, rng_seed: int | None = None, **overrides: Any
) -> CanopenEmulator:
    """The emulated CANopen nodes that serve ``rig`` (the registry's entry)."""
    return CanopenEmulator.for_rig(rig, faults, rng_seed, **overrides)
