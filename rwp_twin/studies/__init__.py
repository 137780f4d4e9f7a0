"""Design and robustness studies at scale: a TOML spec expanded into scenarios, run in chunks
of the compiled batch as Dask tasks, stored as Parquet, summarised and plotted.

- :mod:`~rwp_twin.studies.spec`: the spec and its validation;
- :mod:`~rwp_twin.studies.expand`: scenarios (grid × Monte Carlo draws) and chunks;
- :mod:`~rwp_twin.studies.chunk`: one chunk on a worker (parameters, designs, ``run_batch``);
- :mod:`~rwp_twin.studies.dask_run`: the local cluster or a scheduler, progress, resume;
- :mod:`~rwp_twin.studies.store`: the output folder (Parquet, summary CSV);
- :mod:`~rwp_twin.studies.report`: the plots.
"""

from rwp_twin.studies.dask_run import StudyRun, run_study
from rwp_twin.studies.spec import SpecError, StudySpec, load_spec

__all__ = ["SpecError", "StudyRun", "StudySpec", "load_spec", "run_study"]
