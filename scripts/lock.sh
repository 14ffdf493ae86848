#!/usr/bin/env bash
# Regenerates requirements/lock.txt (`make lock`): a new venv, the reproduction with its exact
# pins and the development tools (`.[reproduction,mujoco,dev]`; torch==2.13.0 comes from the
# `reproduction` extra, so nothing resolves torch unpinned), then `pip freeze`. Review the diff.
set -euo pipefail
cd "$(dirname "$0")/.."
VENV=.venv-lock
rm -rf "$VENV"
"${PYTHON:-python3}" -m venv "$VENV"
"$VENV/bin/python" -m pip install --quiet --upgrade pip
"$VENV/bin/python" -m pip install --quiet -e ".[reproduction,mujoco,dev]"
{
    cat <<'HEADER'
# The reproduction's lock: every package of the environment `make install` builds, exactly
# (CPython 3.11, Linux x86-64), used there as constraints: pip install -c requirements/lock.txt
# -e ".[reproduction,mujoco,dev]". torch is pinned here as torch==2.13.0 (pip takes the CPU
# build where one is on the machine, as on the project's machines). Regenerate with
# `make lock` (scripts/lock.sh) after changing an extra's pins; tests/test_packaging.py checks
# that this file and the extras agree.
HEADER
    # A local build label (+cpu) names the machine's build, not the release: pin the release.
    "$VENV/bin/python" -m pip freeze --exclude-editable | sed -E 's/^(torch==[0-9.]+)\+[a-z0-9]+$/\1/'
} >requirements/lock.txt
rm -rf "$VENV"
echo "wrote requirements/lock.txt ($(grep -vc '^#' requirements/lock.txt) packages)"
