#!/usr/bin/env bash
# The light install: build advguide's wheel, install it core-only (no extras) in a fresh Python 3.10 venv, and run the
# numeric core's tests there against the installed wheel (not this checkout). Prints the venv's size.
#   bash .ci/core_install.sh [VENV_DIR]     (default: a temporary folder, removed afterwards)
set -euo pipefail
cd "$(dirname "$0")/.."
repo=$PWD
py=$(bash .ci/find-python 3.10)
work=$(mktemp -d)
venv="${1:-$work/venv}"
trap 'rm -rf "$work"' EXIT
"$py" -m venv "$venv"
"$venv/bin/python" -m pip install -q --upgrade pip
"$venv/bin/python" -m pip wheel -q --no-deps -w "$work/dist" "$repo"
"$venv/bin/python" -m pip install -q "$work"/dist/advguide-*.whl
mb=$(du -sm "$venv" | cut -f1)
echo "== core-only venv: $mb MB, $("$venv/bin/python" -m pip list --format=freeze | wc -l) packages"
if [ "$mb" -ge 1000 ]; then echo "FAIL: the core-only install is $mb MB (the light install must stay well under 1 GB)"; exit 1; fi
"$venv/bin/python" -m pip install -q pytest hypothesis           # the test runner only: not part of the install
cp -r tests/core "$work/tests"                                   # outside the checkout: the installed package is tested
cd "$work" && "$venv/bin/python" -m pytest -q -p no:cacheprovider tests
