"""The MIT-mode actuators (CubeMars AK series and their clones) on classic CAN.

The 8-byte frames and the per-model ranges (:mod:`~rwp_twin.can.mit.codec`), the host
side, torque only with kp = kd = 0 (:mod:`~rwp_twin.can.mit.protocol`), the emulated
actuators (:mod:`~rwp_twin.can.mit.emulator`) and malformed frames for fault
injection (:mod:`~rwp_twin.can.mit.garbage`). Docs: docs/can.md.
"""
