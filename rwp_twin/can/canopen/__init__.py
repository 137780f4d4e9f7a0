"""The CANopen drive family: CiA 402 cyclic synchronous torque and the EPOS2's Current Mode.

Built on the ``canopen`` package (object dictionaries from EDS files, the
emulated nodes' SDO servers, NMT slaves and EMCY producers). The host side
is :mod:`~rwp_twin.can.canopen.protocol`, the emulated nodes
:mod:`~rwp_twin.can.canopen.emulator`; the project's own EDS files are in
``eds/``. docs/can.md describes both.
"""
