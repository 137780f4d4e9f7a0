"""Package data: the files the code reads at run time (see :mod:`rwp_twin.shipped`)."""
