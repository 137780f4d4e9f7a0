"""The CiA 402 power state machine as an emulated drive plays it: pure logic, no bus.

Transitions on controlword writes (CiA 402 §6.3, the commands' bit patterns):

====================  ==================  ==========================================
command               bits (mask, value)  from → to
====================  ==================  ==========================================
shutdown              0x87, 0x06          SWITCH_ON_DISABLED, SWITCHED_ON,
                                          OPERATION_ENABLED → READY_TO_SWITCH_ON
switch on             0x8F, 0x07          READY_TO_SWITCH_ON → SWITCHED_ON;
                                          OPERATION_ENABLED → SWITCHED_ON
enable operation      0x8F, 0x0F          READY_TO_SWITCH_ON, SWITCHED_ON,
                                          QUICK_STOP_ACTIVE → OPERATION_ENABLED
disable voltage       0x82, 0x00          any powered state → SWITCH_ON_DISABLED
quick stop            0x86, 0x02          READY_TO_SWITCH_ON, SWITCHED_ON →
                                          SWITCH_ON_DISABLED; OPERATION_ENABLED →
                                          QUICK_STOP_ACTIVE
fault reset           bit 7 rising edge   FAULT → SWITCH_ON_DISABLED
====================  ==================  ==========================================

Any other command in a state is ignored, as drives do. A fault (the consumer
heartbeat timing out, an injected error) goes to FAULT at once (the fault
reaction of a torque drive is to cut the torque) and latches the error code
until a fault reset. Torque flows only in OPERATION_ENABLED; QUICK_STOP_ACTIVE
holds zero torque (quick stop option code 6: stay in quick stop).
"""

from __future__ import annotations

from dataclasses import dataclass, field

from rwp_twin.can.canopen.dictionary import (
    STATUS_REMOTE,
    STATUS_VOLTAGE_ENABLED,
    DriveState,
)

_POWERED = frozenset(
    {
        DriveState.READY_TO_SWITCH_ON,
        DriveState.SWITCHED_ON,
        DriveState.OPERATION_ENABLED,
        DriveState.QUICK_STOP_ACTIVE,
    }
)


@dataclass
class Cia402Drive:
    """One drive's power state, mode and latched error."""

    supported_modes: frozenset[int]
    """Modes of operation (0x6060) the drive accepts."""
    state: DriveState = DriveState.SWITCH_ON_DISABLED
    mode: int = 0
    """Mode of operation in effect (0x6061)."""
    controlword: int = 0
    error_code: int = 0
    """0x603F: the latched fault's EMCY code, 0 when none."""
    transitions: list[str] = field(default_factory=list)
    """``OLD→NEW`` for every state change, oldest first."""

    @property
    def statusword(self) -> int:
        """0x6041 as the drive reports it now."""
        word = int(self.state) | STATUS_REMOTE
        if self.state in _POWERED:
            word |= STATUS_VOLTAGE_ENABLED
        return word

    @property
    def torque_on(self) -> bool:
        """True while the drive applies its set-point."""
        return self.state == DriveState.OPERATION_ENABLED

    def accepts_mode(self, mode: int) -> bool:
        """Whether a write of ``mode`` to 0x6060 is accepted."""
        return mode in self.supported_modes

    def control(self, word: int) -> None:
        """A write of ``word`` to the controlword (0x6040)."""
        rising_reset = word & 0x80 and not self.controlword & 0x80
        self.controlword = word
        state = self.state
        if state == DriveState.FAULT:
            if rising_reset:
                self.error_code = 0
                self._go(DriveState.SWITCH_ON_DISABLED)
            return
        if word & 0x80:
            return  # fault reset outside FAULT: no transition
        if word & 0x82 == 0x00:
            if state in _POWERED:
                self._go(DriveState.SWITCH_ON_DISABLED)
        elif word & 0x86 == 0x02:
            if state == DriveState.OPERATION_ENABLED:
                self._go(DriveState.QUICK_STOP_ACTIVE)
            elif state in (DriveState.READY_TO_SWITCH_ON, DriveState.SWITCHED_ON):
                self._go(DriveState.SWITCH_ON_DISABLED)
        elif word & 0x87 == 0x06:
            if state in (
                DriveState.SWITCH_ON_DISABLED,
                DriveState.SWITCHED_ON,
                DriveState.OPERATION_ENABLED,
            ):
                self._go(DriveState.READY_TO_SWITCH_ON)
        elif word & 0x8F == 0x07:
            if state in (DriveState.READY_TO_SWITCH_ON, DriveState.OPERATION_ENABLED):
                self._go(DriveState.SWITCHED_ON)
        elif word & 0x8F == 0x0F and state in (
            DriveState.READY_TO_SWITCH_ON,
            DriveState.SWITCHED_ON,
            DriveState.QUICK_STOP_ACTIVE,
        ):
            self._go(DriveState.OPERATION_ENABLED)

    def fault(self, code: int) -> bool:
        """Enter FAULT with EMCY ``code``; False if already faulted (nothing new to report)."""
        if self.state == DriveState.FAULT:
            return False
        self.error_code = code
        self._go(DriveState.FAULT)
        return True

    def reset(self) -> None:
        """NMT reset node: back to SWITCH_ON_DISABLED with no error latched."""
        self.error_code = 0
        self.controlword = 0
        if self.state != DriveState.SWITCH_ON_DISABLED:
            self._go(DriveState.SWITCH_ON_DISABLED)

    def _go(self, new: DriveState) -> None:
        self.transitions.append(f"{self.state.name}→{new.name}")
        self.state = new
