#!/usr/bin/env bash
# The library alone on the lowest dependency versions it claims (`make test-lowest`).
#
# Creates a new venv, installs the library (with its `report` extra, without the reproduction)
# in ONE pip command with requirements/lowest.txt as constraints and torch pinned, checks that
# every floor was installed exactly, and runs the library's part of the default test tier
# (`-m "not slow and not integration and not reproduction"`, tests/conftest.py) against the
# installed package, not against src/.
#
#   TORCH=2.13.0 (default)   the torch pip installs: no CPU build of an older torch is on the
#                            project machines' registry (see requirements/lowest.txt)
#   SYSTEM_PYTHON=PATH       instead, a venv with --system-site-packages on that Python, whose
#                            own torch (and numpy) are kept: for example Debian's python3-torch
#                            1.13.1, a CPU build of the torch floor (`apt-get install
#                            python3-torch`, then SYSTEM_PYTHON=/usr/bin/python3)
#   LOWEST_VENV=DIR          where the venv goes (default .venv-lowest; it is made anew)
#   WORKERS=2                pytest-xdist workers
set -euo pipefail
cd "$(dirname "$0")/.."
VENV="${LOWEST_VENV:-.venv-lowest}"
TORCH="${TORCH:-2.13.0}"
WORKERS="${WORKERS:-2}"
start=$SECONDS

rm -rf "$VENV"
constraints="$VENV/constraints.txt"
if [ -n "${SYSTEM_PYTHON:-}" ]; then
    "$SYSTEM_PYTHON" -m venv --system-site-packages "$VENV"
    "$VENV/bin/python" -c "import torch" || {
        echo "SYSTEM_PYTHON=$SYSTEM_PYTHON has no importable torch" >&2
        exit 1
    }
    # The system's own packages stay: a constraint would make pip shadow them in the venv.
    present=$("$VENV/bin/python" -m pip list --format=freeze 2>/dev/null | cut -d= -f1 |
        tr 'A-Z_' 'a-z-')
    grep -v '^#' requirements/lowest.txt | while read -r line; do
        [ -z "$line" ] && continue
        name=$(echo "${line%%==*}" | tr 'A-Z_' 'a-z-')
        echo "$present" | grep -qx "$name" && echo "kept from $SYSTEM_PYTHON: $name" >&2 ||
            echo "$line"
    done >"$constraints"
    torch_pin=()
else
    "${PYTHON:-python3}" -m venv "$VENV"
    grep -v '^#' requirements/lowest.txt >"$constraints"
    torch_pin=("torch==$TORCH")
fi
"$VENV/bin/python" -m pip install --quiet --upgrade pip
# One pip command: torch pinned next to everything else (an unpinned resolve pulls a CUDA
# build of a newer torch), the floors as constraints, the test runner.
"$VENV/bin/python" -m pip install --quiet -c "$constraints" "${torch_pin[@]}" ".[report]" \
    pytest pytest-xdist
"$VENV/bin/python" -m pip check

# Every constrained floor is what got installed (a constraint cannot be silently widened, but
# a typo in a name would constrain nothing).
"$VENV/bin/python" - "$constraints" <<'EOF'
import importlib.metadata as metadata
import sys

import simtune

wanted = {}
for line in open(sys.argv[1]):
    name, _, version = line.strip().partition("==")
    if name:
        wanted[name] = version
names = ["torch", "botorch", "gpytorch", "linear_operator", "numpy", "scipy", "threadpoolctl",
         "tqdm", "matplotlib"]
for name in names:
    print(f"{name:16} {metadata.version(name)}")
wrong = {n: (v, metadata.version(n)) for n, v in wanted.items() if metadata.version(n) != v}
assert not wrong, f"installed versions differ from the floors: {wrong}"
assert "site-packages" in simtune.__file__, f"simtune imported from {simtune.__file__}"
print(f"simtune          {simtune.__version__} from the installed package")
EOF

echo "== installed in $((SECONDS - start)) s; the library's part of the default tier:"
OMP_NUM_THREADS=1 OPENBLAS_NUM_THREADS=1 MKL_NUM_THREADS=1 \
    "$VENV/bin/python" -m pytest -p no:cacheprovider -q -n "$WORKERS" \
    -m "not slow and not integration and not reproduction"
echo "== test-lowest passed in $((SECONDS - start)) s"
