"""The packaging (docs/architecture.md, "Packaging"): the library's dependencies are lower
bounds that cover every package it imports, the floors are what `make test-lowest` installs,
the reproduction's extra pins exactly what the lock pins, and the optional features name the
extra to install when their dependency is missing.

Oracles: pyproject.toml, requirements/*.txt and the import statements of the library's modules
(the scan of tests/test_layers.py).
"""

from __future__ import annotations

import importlib.metadata
import re
import sys
import tomllib
from pathlib import Path

import numpy as np
import pytest
from packaging.requirements import Requirement
from packaging.version import Version

from simtune.errors import MissingDependencyError
from test_layers import SOURCE, _imports, _in_reproduction, _module_name

ROOT = Path(__file__).resolve().parents[1]
PROJECT = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
EXTRAS = PROJECT["optional-dependencies"]
#: Distribution of each third-party package the library imports, and where it is declared.
DISTRIBUTION = {"botorch_community": "botorch"}
OPTIONAL = {"matplotlib": "report"}


def _name(name: str) -> str:
    return re.sub(r"[-_.]+", "-", name).lower()


def _pins(path: Path) -> dict[str, str]:
    pins = {}
    for line in path.read_text().splitlines():
        line = line.split("#")[0].strip()
        if line:
            requirement = Requirement(line)
            (specifier,) = requirement.specifier
            assert specifier.operator == "==", line
            pins[_name(requirement.name)] = specifier.version
    return pins


def _floors(requirements: list[str]) -> dict[str, str]:
    floors = {}
    for text in requirements:
        requirement = Requirement(text)
        operators = [s.operator for s in requirement.specifier]
        assert operators == [">="], f"{text}: the library's dependencies are lower bounds only"
        floors[_name(requirement.name)] = next(iter(requirement.specifier)).version
    return floors


def test_the_library_dependencies_are_lower_bounds_without_the_reproductions() -> None:
    floors = _floors(PROJECT["dependencies"])
    assert {"torch", "botorch", "gpytorch", "numpy", "scipy"} <= set(floors)
    assert not {"matplotlib", "numba", "fancy-gym", "mujoco", "dask"} & set(floors)


def test_every_package_the_library_imports_is_declared() -> None:
    declared = set(_floors(PROJECT["dependencies"]))
    stdlib = set(sys.stdlib_module_names)
    missing = set()
    for path in sorted(SOURCE.rglob("*.py")):
        name = _module_name(path)
        if _in_reproduction(name) or name == "simtune.__main__":
            continue
        for _, module in _imports(path):
            top = module.split(".")[0]
            if top in stdlib or top in ("simtune", "__future__", ""):
                continue
            if top in OPTIONAL:
                extra = EXTRAS[OPTIONAL[top]]
                assert any(_name(Requirement(r).name) == _name(top) for r in extra), top
            elif _name(DISTRIBUTION.get(top, top)) not in declared:
                missing.add(f"{top} ({name})")
    assert not missing, f"imported by the library but not in its dependencies: {missing}"


def test_the_lowest_versions_are_the_claimed_floors() -> None:
    floors = _floors(PROJECT["dependencies"]) | _floors(EXTRAS["report"])
    lowest = _pins(ROOT / "requirements" / "lowest.txt")
    # torch is the one floor not installed there (requirements/lowest.txt says why).
    assert "torch" not in lowest
    floors.pop("torch")
    assert set(lowest) == set(floors)
    for name, version in lowest.items():
        assert Version(version) == Version(floors[name]), (name, version, floors[name])


def test_the_reproduction_pins_exactly_what_the_lock_pins() -> None:
    lock = _pins(ROOT / "requirements" / "lock.txt")
    assert lock["torch"] == "2.13.0"
    assert "simtune" not in lock
    for extra in ("reproduction", "mujoco"):
        for text in EXTRAS[extra]:
            requirement = Requirement(text)
            if _name(requirement.name) == "simtune":
                continue
            (specifier,) = requirement.specifier
            assert specifier.operator == "==", f"{extra}: {text} is not an exact pin"
            assert lock[_name(requirement.name)] == specifier.version, text
    # and the lock satisfies the library's own ranges
    for text in PROJECT["dependencies"]:
        requirement = Requirement(text)
        assert requirement.specifier.contains(lock[_name(requirement.name)]), text


def test_make_install_uses_the_lock_and_pins_torch_in_the_same_command() -> None:
    makefile = (ROOT / "Makefile").read_text()
    (line,) = [line for line in makefile.splitlines() if "pip install --quiet -c" in line]
    assert "$(LOCK)" in line and ".[reproduction,mujoco,dev]" in line
    assert "LOCK := requirements/lock.txt" in makefile


def test_les_names_the_botorch_it_needs(monkeypatch: pytest.MonkeyPatch) -> None:
    from simtune.optimizers import les

    monkeypatch.setattr(les.importlib.metadata, "version", lambda name: "0.12.0")
    assert "botorch 0.12.0" in les.missing_library()
    with pytest.raises(MissingDependencyError, match=r"simtune\[les\]"):
        les.LES(np.zeros(2), bounds=(-np.ones(2), np.ones(2)), lengthscale=0.3)
    monkeypatch.setattr(les.importlib.metadata, "version", lambda name: "0.18.1")
    assert les.missing_library() is None


def test_the_report_names_its_extra_without_matplotlib(monkeypatch: pytest.MonkeyPatch) -> None:
    from simtune.storage import report

    monkeypatch.setitem(sys.modules, "matplotlib.figure", None)  # import fails
    with pytest.raises(MissingDependencyError, match=r"simtune\[report\]"):
        report._figure()


def test_the_installed_versions_satisfy_the_library_ranges() -> None:
    # In every environment the tests run in (the lock's, the lowest, a lab's).
    for text in PROJECT["dependencies"]:
        requirement = Requirement(text)
        installed = importlib.metadata.version(requirement.name)
        assert requirement.specifier.contains(installed, prereleases=True), (text, installed)
