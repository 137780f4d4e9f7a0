"""The controller exported as C for a microcontroller, proved equal to the twin's step.

Modules:

- :mod:`rwp_twin.export.spec`: what one export holds (parameters, estimator, controller,
  supervisor limits) and its provenance;
- :mod:`rwp_twin.export.c`: the C source rendered from the templates in ``templates/``,
  and the gains alone (``export gains``);
- :mod:`rwp_twin.export.build`: compiling the export with the host's C compiler and
  calling it through ctypes;
- :mod:`rwp_twin.export.reference`: the twin's loop step as the firmware runs it (control
  step, mode band, supervisor), in Python;
- :mod:`rwp_twin.export.verify`: the lockstep of the C and the Python step on closed
  loops of the twin;
- :mod:`rwp_twin.export.loop`: the simulated plant with the exported C as the whole loop
  step (``simulate --controller c:DIR``), and the C as an emulated rig's own firmware
  (``emulate --firmware DIR``);
- :mod:`rwp_twin.export.target`: the Cortex-M4F and Cortex-M3 builds and the lockstep
  under qemu-system-arm.

Docs: docs/firmware.md.
"""
