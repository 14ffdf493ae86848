"""The test tiers (tests/conftest.py INTEGRATION) name real tests, and every command family of
the CLI has a real subprocess round trip in the default tier."""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

import pytest

from conftest import INTEGRATION

ROOT = Path(__file__).resolve().parents[1]


def _test_functions(path: Path) -> set[str]:
    tree = ast.parse(path.read_text())
    return {
        node.name
        for node in ast.walk(tree)
        if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef) and node.name.startswith("test")
    }


def test_every_integration_entry_names_an_existing_file_and_test() -> None:
    # A typo here would silently keep a long test in the five-minute default tier.
    for relative, names in INTEGRATION.items():
        path = ROOT / relative
        assert path.is_file(), f"{relative} in INTEGRATION does not exist"
        missing = set(names or ()) - _test_functions(path)
        assert not missing, f"{relative}: no tests named {sorted(missing)}"


FAMILIES = {
    "study": "create",
    "demo": "--out",
    "experiment": "pendulum",
    "bench": "synthetic",
    "plot": "synthetic",
    "figures": "toy",
    "pretrain": "fancy-gym",
}


@pytest.mark.parametrize("family", sorted(FAMILIES))
def test_each_command_family_answers_in_a_real_process(family: str) -> None:
    """`python -m simtune FAMILY --help` in a subprocess: the entry point, the registration of
    the family and its imports work outside pytest (the families' real runs, which take
    minutes, are in the integration tier; the study CLI's round trip is in the default tier,
    tests/storage/test_study_cli.py)."""
    out = subprocess.run(
        [sys.executable, "-m", "simtune", family, "--help"],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert out.returncode == 0, out.stderr[-2000:]
    assert FAMILIES[family] in out.stdout, out.stdout[-2000:]
