"""Studies of many runs (issue 6): Monte Carlo sweeps over randomised vehicles, and gain tuning with Optuna.

``sweep`` flies one scenario K times, each with a vehicle drawn from ``--vary`` specs and its own noise
seed; ``tune`` searches a scheme's high-level gains. Both run their flights through :mod:`engine` — serially,
on a local Dask cluster or on a user's — with results that do not depend on where they ran.
"""
