#!/usr/bin/env bash
# The published peers of bench/bench_engine.py, in a venv of their own (benchmark-only, never a dependency of
# actseg; bench/.peers*/ is gitignored). Two of them need torch: the default PyPI wheel with its CUDA
# libraries is several GB (about 6 GB installed).
#   bash bench/peers/setup_venv.sh [venv dir, default bench/.peers-venv]
set -euo pipefail
here="$(cd "$(dirname "$0")" && pwd)"
venv="${1:-$(dirname "$here")/.peers-venv}"
python="${PYTHON:-python3}"
test -x "$venv/bin/python" || "$python" -m venv "$venv"
"$venv/bin/python" -m pip install -q --upgrade pip
# Versions the adapters were written against (their APIs and model details are described in README.md).
"$venv/bin/python" -m pip install -q "changepoint==0.4.0" "bayesian-changepoint==1.2.1" "multivariate-bocd==0.1.0"
"$venv/bin/python" - <<'PY'
from importlib.metadata import version
for name in ("changepoint", "bayesian-changepoint", "multivariate-bocd", "torch", "numpy"):
    print(f"{name} {version(name)}")
PY
echo "peers venv ready: $venv (bench/bench_engine.py finds it there, or pass --peers-python)"
