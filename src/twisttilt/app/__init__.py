"""The application layer: what each ``twisttilt`` command does (:mod:`commands`, :mod:`experiments`) and the
command line that parses options and prints (:mod:`cli`).

This package imports nothing heavy, so the command line can build its parser (and answer ``--help``) without
loading MuJoCo, numba, matplotlib, pandas, Dask or Optuna; the commands import those when they run.
"""

DEFAULT_SCENARIO = "composite-40s"
"""The scenario ``fly`` and ``compare`` fly when none is named."""
