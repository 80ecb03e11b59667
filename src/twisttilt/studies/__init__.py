"""Studies of many runs (issue 6): Monte Carlo sweeps over randomised vehicles, and gain tuning with Optuna.

``sweep`` flies one scenario K times, each with a vehicle drawn from ``--vary`` specs and its own noise
seed; ``tune`` searches a scheme's high-level gains. Both run their flights through :mod:`engine` — serially,
on a local Dask cluster or on a user's — with results that do not depend on where they ran.
"""

# The tuning defaults live here, not in :mod:`tune`, so that ``twisttilt --help`` can show them without
# importing the study engine (pandas, Dask, Optuna).
DEFAULT_TUNE_SCENARIO = "composite-40s"
"""Scenario that ``twisttilt tune`` flies by default."""
DEFAULT_TUNE_DURATION_S = 20.0
"""Seconds of it each trial flies by default: translation, yaw and pitch (roll follows at 19 s)."""
DEFAULT_TUNE_SEEDS = 3
"""Noise seeds per trial by default."""
