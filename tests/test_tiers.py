"""The test tiers (tests/conftest.py INTEGRATION) name real tests, and every command family of
the CLI has a real subprocess round trip in the default tier."""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

import pytest

from conftest import INTEGRATION, LES_TESTS, REPRODUCTION, in_reproduction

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


def test_every_test_of_the_reproduction_is_marked() -> None:
    """A test module that imports the reproduction (tasks, experiments, plots, their commands)
    or its dependencies anywhere in the file is in REPRODUCTION, so that `make test-lowest`
    (the library alone) deselects it; the entries name real paths."""
    from test_layers import _in_reproduction

    heavy = ("matplotlib", "numba", "fancy_gym", "mujoco", "gymnasium", "stable_baselines3")
    for entry in (*REPRODUCTION, *LES_TESTS):
        assert (ROOT / entry).exists(), f"{entry} in tests/conftest.py does not exist"
    unmarked = []
    for path in sorted((ROOT / "tests").rglob("test_*.py")):
        relative = path.relative_to(ROOT).as_posix()
        if in_reproduction(relative):
            continue
        names = [name for _, name in _imports_of(ast.parse(path.read_text()))]
        if any(_in_reproduction(n) or n.split(".")[0] in heavy for n in names):
            unmarked.append(relative)
    assert not unmarked, f"import the reproduction but are not in REPRODUCTION: {unmarked}"


def _imports_of(module: ast.Module) -> list[tuple[int, str]]:
    found = []
    for node in ast.walk(module):
        if isinstance(node, ast.Import):
            found += [(node.lineno, alias.name) for alias in node.names]
        elif isinstance(node, ast.ImportFrom) and node.module and not node.level:
            found.append((node.lineno, node.module))
    return found
