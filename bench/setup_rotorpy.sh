#!/bin/sh
# Create RotorPy's own environment for bench/bench_all.py: bench/.venv-rotorpy (gitignored), from the package index.
# RotorPy 3.0.0 pulls in numpy, scipy, matplotlib, cvxopt, gymnasium, pyyaml, tqdm; its batched mode
# (rotorpy.simulate.simulate_batch) also imports torch, roma and torchdiffeq, which it does not declare.
# Set ROTORPY_BATCHED=0 to skip those (torch is several GB); the table then says the batched rows are skipped.
set -e
here=$(cd "$(dirname "$0")" && pwd)
venv="$here/.venv-rotorpy"
stamp="$venv/.installed"
python=${PYTHON:-python3}
[ -f "$stamp" ] && exit 0
[ -x "$venv/bin/python" ] || "$python" -m venv "$venv"
"$venv/bin/python" -m pip install --quiet 'rotorpy==3.0.0'
if [ "${ROTORPY_BATCHED:-1}" != 0 ]; then
  "$venv/bin/python" -m pip install --quiet 'torch>=2,<3' 'roma>=1.5,<2' 'torchdiffeq>=0.2,<1' \
    || echo "setup_rotorpy.sh: torch/roma/torchdiffeq did not install; RotorPy's batched rows will be skipped" >&2
fi
touch "$stamp"
