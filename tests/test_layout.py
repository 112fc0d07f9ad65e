"""The package layout: which parts import without dolfinx, and how long a function may be."""

import ast
import json
import subprocess
import sys
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / "qcfem"

#: Longest function (``def`` line to last line, docstring included) allowed in qcfem/.
MAX_FUNCTION_LINES = 80

#: Modules that work on numpy arrays alone: importing them must not load dolfinx,
#: PETSc or UFL (``qcfem --help`` and the geometry of a remesh need none of them).
WITHOUT_DOLFINX = (
    "qcfem",
    "qcfem.options",
    "qcfem.reports",
    "qcfem.errors",
    "qcfem.parallel",
    "qcfem.geometry.metrics",
    "qcfem.geometry.projection",
    "qcfem.geometry.parallel_search",
    "qcfem.remeshing.passes",
    "qcfem.remeshing.halo",
    "qcfem.remeshing.polish",
    "qcfem.remeshing.sliding",
    "qcfem.cli",
    "qcfem.examples",
    "qcfem.examples.shapes",
)

HEAVY = ("dolfinx", "petsc4py", "ufl", "basix", "ffcx")


def _subpackage_modules(folder: str) -> list[str]:
    return sorted(
        f"qcfem.{folder}.{p.stem}" for p in (PACKAGE / folder).glob("*.py") if p.stem != "__init__"
    )


@pytest.mark.parametrize("extra", [(), tuple(_subpackage_modules("cli"))], ids=["core", "cli"])
def test_numpy_modules_import_without_dolfinx(extra: tuple[str, ...]) -> None:
    """geometry/, the remesh passes on arrays and cli/ import without dolfinx or PETSc."""
    modules = WITHOUT_DOLFINX + extra
    code = (
        "import importlib, json, sys\n"
        f"for name in {list(modules)!r}:\n"
        "    importlib.import_module(name)\n"
        f"print(json.dumps(sorted(m for m in sys.modules if m.split('.')[0] in {HEAVY!r})))\n"
    )
    run = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert run.returncode == 0, run.stderr[-2000:]
    assert json.loads(run.stdout.strip().splitlines()[-1]) == []


def _long_functions() -> list[str]:
    found = []
    for path in sorted(PACKAGE.rglob("*.py")):
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef):
                lines = node.end_lineno - node.lineno + 1
                if lines > MAX_FUNCTION_LINES:
                    found.append(f"{path.relative_to(PACKAGE.parent)}:{node.lineno} {node.name}")
    return found


def test_no_function_is_longer_than_80_lines() -> None:
    assert _long_functions() == []


def test_subpackages_are_one_level_deep() -> None:
    """qcfem/ holds modules and subpackages of modules, nothing deeper."""
    nested = [
        str(p.relative_to(PACKAGE))
        for p in PACKAGE.glob("*/*/__init__.py")
        if "__pycache__" not in p.parts
    ]
    assert nested == []
