#!/usr/bin/env bash
# The test suite: library in step with notebooks, notebooks clean, lint, nbdev_test, pytest.
set -euo pipefail
cd "$(dirname "$0")/.."
export HF_HUB_OFFLINE=1 TRANSFORMERS_OFFLINE=1 MPLBACKEND=Agg PATH="$PWD/.venv/bin:$PATH"
# Two test workers on two cores: one BLAS/OpenMP thread each. Unset, every worker (and every rank a distributed test
# spawns) starts one thread per core and they spin against each other: nbdev_test took 4 min 8 s, and 1 min 2 s with it.
export OMP_NUM_THREADS="${OMP_NUM_THREADS:-1}" MKL_NUM_THREADS="${MKL_NUM_THREADS:-1}"
workers="${ADVGUIDE_TEST_WORKERS:-2}"
snap() { find "$@" -type f \( -name '*.py' -o -name '*.ipynb' \) -not -path '*/.ipynb_checkpoints/*' | sort | xargs md5sum; }
echo "== nbdev_export leaves advguide/ unchanged"
before=$(snap advguide); nbdev_export; after=$(snap advguide)
if [ "$before" != "$after" ]; then diff <(echo "$before") <(echo "$after") || true
  echo "FAIL: advguide/ was out of step with nbs/ (run nbdev_export and commit)"; exit 1; fi
echo "== notebooks are clean (nbdev_clean)"
before=$(snap nbs); nbdev_clean; after=$(snap nbs)
if [ "$before" != "$after" ]; then diff <(echo "$before") <(echo "$after") || true
  echo "FAIL: notebooks were not clean (run nbdev_clean and commit)"; exit 1; fi
echo "== notebooks' outputs were made from their current code (nbs/outputs.json; make outputs regenerates them)"
python .ci/outputs.py --check
echo "== ruff: unused/undefined names, statements joined by semicolons, lines over 150 (pyproject.toml)"
ruff check advguide tests benchmarks pilots .ci nbs
echo "== nbdev_test (slow cells skipped)"
nbdev_test --n_workers "$workers" --timing
echo "== the light install: wheel, core-only, Python 3.10 venv, numeric core tests"
bash .ci/core_install.sh
echo "== pytest tests/"
python -m pytest tests -q -p no:cacheprovider -n "$workers" --dist loadscope --durations=10
