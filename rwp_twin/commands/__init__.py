"""Sub-commands of the ``rwp-twin`` CLI, one module each (see :mod:`rwp_twin.cli`)."""
