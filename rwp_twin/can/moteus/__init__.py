"""The mjbots moteus family over CAN-FD, on mjbots' own ``moteus`` package.

The host side (:mod:`~rwp_twin.can.moteus.protocol`: position mode with both gains at
zero, so the feed-forward torque is the command and moteus's watchdog guards it; one
query of mode, position, velocity, torque, fault, voltage and temperature per tick), the
emulated controllers (:mod:`~rwp_twin.can.moteus.emulator`) and malformed frames for
fault injection (:mod:`~rwp_twin.can.moteus.garbage`). Register layouts, scaling and
frame building come from the ``moteus`` package. Docs: docs/can.md.
"""
