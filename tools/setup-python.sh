#!/usr/bin/env bash
# Creates the Python environment of the Gymnasium trace recorder at .cache/venv (relative to the
# repository root) from the pinned tools/requirements.txt, installing from PyPI.
#
# Idempotent: an existing venv is reused and pip only installs what is missing or differs from the
# pins. A stamp file records the requirements it was built from, so an unchanged setup returns
# without touching the network.
#
# Usage: bash tools/setup-python.sh        (then: .cache/venv/bin/python tools/record_traces.py
#        or tools/record_box2d_traces.py)
set -euo pipefail

root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
venv="$root/.cache/venv"
req="$root/tools/requirements.txt"
stamp="$venv/.requirements.stamp"
python="${PYTHON:-python3}"

if [[ -f "$stamp" ]] && cmp -s "$req" "$stamp" && [[ -x "$venv/bin/python" ]]; then
    echo "python venv at $venv is up to date"
    exit 0
fi

if [[ ! -x "$venv/bin/python" ]]; then
    mkdir -p "$root/.cache"
    "$python" -m venv "$venv"
fi
"$venv/bin/python" -m pip install --disable-pip-version-check --quiet --upgrade pip
"$venv/bin/python" -m pip install --disable-pip-version-check --quiet -r "$req"
cp "$req" "$stamp"
"$venv/bin/python" -c 'import gymnasium, numpy; print(f"gymnasium {gymnasium.__version__}, numpy {numpy.__version__}")'
