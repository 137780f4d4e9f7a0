"""The controller exported as C for a microcontroller, proved equal to the twin's step.

Modules:

- ``spec``: what one export holds (parameters, estimator, controller, supervisor limits)
  and its provenance (:class:`~rwp_twin.export.spec.ExportSpec`);
- ``c``: the C source rendered from the templates in ``templates/`` and the gains alone
  (``export gains``);
- ``build``: compiling the export with the host's C compiler and calling it through ctypes;
- ``reference``: the twin's loop step as the firmware runs it (control step, mode band,
  supervisor), in Python;
- ``loop``: the simulated plant with the exported C as the whole loop step
  (``simulate --controller c:DIR``), and the C as an emulated rig's own firmware
  (``emulate --firmware DIR``);
- ``verify``: the lockstep of the C and the Python step on closed loops of the twin.

Docs: docs/firmware.md.
"""
