"""System identification: measured logs → the lumped current-input model → a parameter file.

- :mod:`~rwp_twin.identify.logs`: readers (recordings, the authors' CSV, mapped CSV);
- :mod:`~rwp_twin.identify.model`: the lumped model and its compiled open-loop simulator;
- :mod:`~rwp_twin.identify.derivatives`: smoothed derivatives on uneven time stamps;
- :mod:`~rwp_twin.identify.fit`: equation-error start, output-error fit, standard errors;
- :mod:`~rwp_twin.identify.physical`: lumped constants ↔ a docs/design.md §6 parameter set;
- :mod:`~rwp_twin.identify.validate`: open-loop prediction of held-out logs;
- :mod:`~rwp_twin.identify.crossval`: refits without each log (or kind) and their predictions;
- :mod:`~rwp_twin.identify.structure`: the candidate model structures (friction terms, lag);
- :mod:`~rwp_twin.identify.choose`: ``--model auto``, the structure chosen by cross-validation;
- :mod:`~rwp_twin.identify.uncertainty`: the covariance table, its bootstrap check, plants drawn;
- :mod:`~rwp_twin.identify.diagnostics`: residual whiteness tests and the friction curves;
- :mod:`~rwp_twin.identify.plot`: measured against predicted traces;
- :mod:`~rwp_twin.identify.offline`: estimators run offline over a log (``rwp-twin estimate``);
- :mod:`~rwp_twin.identify.sensors`: the accelerometers' constants (``identify --sensors``).

User documentation: docs/identification.md.
"""
