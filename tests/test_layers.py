"""The boundary between the library and the paper's reproduction (docs/architecture.md).

The library (maths, optimizers, loop, sources, storage, the study CLI) must never import the
reproduction (tasks, experiments, plots, and the CLI commands that run them): statically, no
import statement anywhere in a library module names them (imports inside functions included),
and dynamically, every library module imports and `simtune study` runs with the reproduction
and the heavy optional dependencies made unimportable.
"""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

from simtune.cli.main import REPRODUCTION_COMMANDS

SOURCE = Path(__file__).resolve().parents[1] / "src" / "simtune"
#: Packages and modules of the reproduction, as dotted names under `simtune`: its layers, the
#: commands `simtune` registers only when they are importable, and the job runner they share.
REPRODUCTION = (
    "simtune.tasks",
    "simtune.experiments",
    "simtune.plots",
    "simtune.cli.jobs",
    *REPRODUCTION_COMMANDS,
)


def _module_name(path: Path) -> str:
    parts = path.relative_to(SOURCE.parent).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _in_reproduction(name: str) -> bool:
    return any(name == r or name.startswith(r + ".") for r in REPRODUCTION)


def library_modules() -> list[str]:
    names = [_module_name(path) for path in sorted(SOURCE.rglob("*.py"))]
    return [name for name in names if not _in_reproduction(name) and name != "simtune.__main__"]


def _imports(path: Path, package: str | None = None) -> list[tuple[int, str]]:
    """(line, dotted name) of every import in the file, inside functions too; relative
    imports resolved against `package` (default: the file's own package)."""
    tree = ast.parse(path.read_text(), filename=str(path))
    if package is None:
        package = _module_name(path)
        if path.name != "__init__.py":
            package = package.rpartition(".")[0]
    found = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found += [(node.lineno, alias.name) for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")
                base = base[: len(base) - node.level + 1]
                module = ".".join([*base, node.module] if node.module else base)
            else:
                module = node.module or ""
            found.append((node.lineno, module))
            found += [(node.lineno, f"{module}.{alias.name}") for alias in node.names]
    return found


def test_the_boundary_lists_real_modules() -> None:
    names = {_module_name(path) for path in SOURCE.rglob("*.py")}
    for name in REPRODUCTION:
        assert name in names, f"{name} is listed as reproduction but does not exist"
    library = library_modules()
    assert "simtune.optimizers.gibo" in library and "simtune.cli.study" in library
    assert "simtune.storage.report" in library  # the study report is the library's
    assert not any(_in_reproduction(name) for name in library)


def test_no_library_module_imports_the_reproduction() -> None:
    offences = []
    for path in sorted(SOURCE.rglob("*.py")):
        name = _module_name(path)
        if _in_reproduction(name) or name == "simtune.__main__":
            continue
        for line, module in _imports(path):
            if _in_reproduction(module):
                offences.append(f"{path.relative_to(SOURCE.parent)}:{line} imports {module}")
    assert not offences, "the library imports the reproduction:\n" + "\n".join(offences)


def test_the_scan_sees_imports_inside_functions(tmp_path: Path) -> None:
    # The static check must catch a lazy or relative import, the usual ways a boundary leaks.
    probe = tmp_path / "probe.py"
    probe.write_text(
        "import numpy\n"
        "def f():\n"
        "    from ..experiments import sweep\n"
        "    import simtune.plots.toy\n"
        "    from simtune.cli import bench\n"
    )
    found = [module for _, module in _imports(probe, package="simtune.storage")]
    leaks = [module for module in found if _in_reproduction(module)]
    assert "simtune.experiments" in leaks and "simtune.plots.toy" in leaks
    assert "simtune.cli.bench" in leaks and "numpy" not in leaks


_BLOCKER = """
import importlib.abc, sys
BLOCKED = {blocked!r}
class Block(importlib.abc.MetaPathFinder):
    def find_spec(self, name, path=None, target=None):
        if any(name == b or name.startswith(b + ".") for b in BLOCKED):
            raise ModuleNotFoundError(f"blocked: {{name}}", name=name)
        return None
sys.meta_path.insert(0, Block())
import importlib
for name in {modules!r}:
    importlib.import_module(name)
from simtune.cli.main import build_parser, main
commands = sorted(build_parser()._subparsers._group_actions[0].choices)
print("commands", ",".join(commands))
try:
    main(["study", "--help"])
except SystemExit as exit:
    print("study --help exit", exit.code)
"""


def test_the_library_imports_and_runs_without_the_reproduction() -> None:
    blocked = [
        *REPRODUCTION,
        "matplotlib",
        "mujoco",
        "fancy_gym",
        "gymnasium",
        "stable_baselines3",
        "dask",
        "numba",
    ]
    modules = library_modules()
    code = _BLOCKER.format(blocked=blocked, modules=modules)
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert out.returncode == 0, out.stderr[-3000:]
    assert "commands study\n" in out.stdout, out.stdout[-2000:]
    assert "study --help exit 0" in out.stdout, out.stdout[-2000:]
