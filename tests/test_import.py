"""The maths core imports without plotting, MuJoCo, fancy_gym, dask or numba."""

from __future__ import annotations

import subprocess
import sys


def test_import_simtune_is_light() -> None:
    code = (
        "import sys, simtune; "
        "heavy = [m for m in ('matplotlib', 'mujoco', 'fancy_gym', 'dask', 'numba', 'gpytorch', "
        "'botorch') if m in sys.modules]; print(','.join(heavy))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "", f"import simtune pulled in {out.stdout.strip()}"
