#!/usr/bin/env bash
# The library's wheel in a lab's environment (`make check-foreign-torch`).
#
# A new venv gets another torch first (the lab's), then the library's wheel with a plain
# `pip install <wheel>`; torch must be the same afterwards (version and files), and the
# README's library example must run (scripts/readme_example.py).
#
#   FOREIGN_TORCH="torch==2.14.1" (default)  the lab's torch; by default a release the library's
#       reproduction does not use (it pins 2.13.0), which an exact pin would have replaced
#   FOREIGN_VENV=DIR   where the venv goes (default .venv-foreign; it is made anew)
#   ALLOW_DOWNLOAD=1   allow pip to download torch or CUDA packages; without it the script
#       stops before installing the lab's torch if any of them would come over the network
#       (a CUDA build is several GB) instead of from files on this machine
set -euo pipefail
cd "$(dirname "$0")/.."
VENV="${FOREIGN_VENV:-.venv-foreign}"
FOREIGN_TORCH="${FOREIGN_TORCH:-torch==2.14.1}"
start=$SECONDS

rm -rf "$VENV"
"${PYTHON:-python3}" -m venv "$VENV"
VENV=$(cd "$VENV" && pwd)
PY="$VENV/bin/python"
"$PY" -m pip install --quiet --upgrade pip

# 1. The lab's torch, after checking where pip would take it from.
"$PY" -m pip install --quiet --dry-run --report "$VENV/torch-report.json" "$FOREIGN_TORCH"
"$PY" - "$VENV/torch-report.json" "${ALLOW_DOWNLOAD:-0}" <<'EOF'
import json, os, re, sys
from urllib.parse import unquote, urlparse

report = json.load(open(sys.argv[1]))
heavy = re.compile(r"^(torch|triton|nvidia-.*|cuda-.*)$")
local, remote = 0, []
for item in report["install"]:
    name, url = item["metadata"]["name"].lower(), item["download_info"]["url"]
    if url.startswith("file:"):
        local += os.path.getsize(unquote(urlparse(url).path))
    elif heavy.match(name):
        remote.append(f"{name} {item['metadata']['version']}")
print(f"the lab's torch: {len(report['install'])} packages, {local / 1e6:.0f} MB from files "
      f"on this machine; to download: {', '.join(remote) or 'no torch or CUDA package'}")
if remote and sys.argv[2] != "1":
    sys.exit("stopping: pip would download torch or CUDA packages (ALLOW_DOWNLOAD=1 to allow)")
EOF
"$PY" -m pip install --progress-bar off "$FOREIGN_TORCH" >"$VENV/torch-install.log"
grep -E "^ *Downloading" "$VENV/torch-install.log" || echo "downloaded: nothing"
torch_state() {
    "$PY" -c 'import importlib.metadata as m, torch
print(m.version("torch"), torch.__version__, torch.__file__, torch.cuda.is_available())'
}
before=$(torch_state)
echo "torch before: $before"

# 2. The library's wheel, built from this tree, installed as a user would.
rm -rf "$VENV/dist"
"$PY" -m pip wheel --quiet --no-deps --wheel-dir "$VENV/dist" .
wheel=$(ls "$VENV"/dist/simtune-*.whl)
echo "wheel: $(basename "$wheel") ($(du -k "$wheel" | cut -f1) kB)"
"$PY" -m pip install --quiet --dry-run --report "$VENV/wheel-report.json" "$wheel"
"$PY" - "$VENV/wheel-report.json" <<'EOF'
import json, sys

names = [f"{i['metadata']['name']} {i['metadata']['version']}"
         for i in json.load(open(sys.argv[1]))["install"]]
print("pip install <wheel> would install: " + ", ".join(names))
assert not any(n.lower().startswith(("torch ", "nvidia", "triton")) for n in names), names
EOF
"$PY" -m pip install --quiet "$wheel"
"$PY" -m pip check
after=$(torch_state)
echo "torch after:  $after"
if [ "$before" != "$after" ]; then
    echo "FAILED: installing the wheel replaced torch" >&2
    exit 1
fi
"$PY" -c 'import importlib.metadata as m
print("installed: " + ", ".join(f"{n} {m.version(n)}" for n in ("simtune", "torch", "botorch",
      "gpytorch", "numpy", "scipy", "threadpoolctl", "tqdm")))'

# 3. The README's library example, with the installed package (not src/) from a directory
# outside the tree.
readme="$PWD/README.md"
example="$PWD/scripts/readme_example.py"
(cd "$VENV" && OMP_NUM_THREADS=1 "$PY" "$example" "$readme")
echo "== check-foreign-torch passed in $((SECONDS - start)) s"
