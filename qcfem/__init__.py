"""qcfem: quasiconformal and Teichmüller maps of surface meshes with FEniCSx.

The public API works with numpy arrays (points and cells in your order) or
with dolfinx objects through :class:`qcfem.SurfaceMesh`::

    import qcfem
    surface = qcfem.load("face.obj")               # validated, distributed
    result = qcfem.lsqc_map(surface, mu=mu)        # least-squares QC map
    result.points, result.mu                       # numpy, input order

The names below are imported on first use, so that ``import qcfem`` (and
``qcfem --help``) does not load dolfinx and PETSc until they are needed.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING

try:  # the PyPI wheel sets up PETSc/MPI; a conda-forge dolfinx needs nothing
    import dolfinx_solver  # noqa: F401
except ImportError:  # pragma: no cover
    pass

__version__ = "0.1.0"

#: Public name -> the module that defines it.
_EXPORTS: dict[str, str] = {
    "MapResult": "qcfem.api",
    "as_surface": "qcfem.api",
    "beltrami_coefficient": "qcfem.api",
    "lsqc_map": "qcfem.api",
    "qc_distortion": "qcfem.api",
    "teichmuller_map": "qcfem.api",
    "InputError": "qcfem.errors",
    "MeshError": "qcfem.errors",
    "QcfemError": "qcfem.errors",
    "SolverError": "qcfem.errors",
    "read_surface": "qcfem.mesh.io",
    "merge_coincident_vertices": "qcfem.mesh.io",
    "self_intersections": "qcfem.geometry.intersections",
    "write_surface": "qcfem.mesh.io",
    "QCIteration": "qcfem.iteration.qc",
    "IterationOptions": "qcfem.options",
    "RemeshOptions": "qcfem.options",
    "ReusePolicy": "qcfem.options",
    "SolverOptions": "qcfem.options",
    "MapReport": "qcfem.reports",
    "RemeshReport": "qcfem.reports",
    "RemeshResult": "qcfem.remeshing.driver",
    "remesh": "qcfem.remeshing.driver",
    "PrescribedBoundary": "qcfem.lsqc.boundary",
    "SurfaceMesh": "qcfem.mesh.surface",
    "create_surface_mesh": "qcfem.mesh.surface",
    "load": "qcfem.mesh.surface",
    "LSQCProblem": "qcfem.lsqc.problem",
    "AngleStructure": "qcfem.lsqc.structure",
    "EquiangularStructure": "qcfem.lsqc.structure",
    "NativeStructure": "qcfem.lsqc.structure",
    "ReferenceStructure": "qcfem.lsqc.structure",
    "ValenceStructure": "qcfem.lsqc.structure",
}

__all__ = [
    "AngleStructure",
    "EquiangularStructure",
    "InputError",
    "IterationOptions",
    "LSQCProblem",
    "MapReport",
    "MapResult",
    "MeshError",
    "NativeStructure",
    "PrescribedBoundary",
    "QCIteration",
    "QcfemError",
    "ReferenceStructure",
    "RemeshOptions",
    "RemeshReport",
    "RemeshResult",
    "ReusePolicy",
    "SolverError",
    "SolverOptions",
    "SurfaceMesh",
    "ValenceStructure",
    "__version__",
    "as_surface",
    "beltrami_coefficient",
    "create_surface_mesh",
    "load",
    "lsqc_map",
    "merge_coincident_vertices",
    "qc_distortion",
    "read_surface",
    "remesh",
    "self_intersections",
    "teichmuller_map",
    "write_surface",
]

if TYPE_CHECKING:  # pragma: no cover
    from qcfem.api import (
        MapResult,
        as_surface,
        beltrami_coefficient,
        lsqc_map,
        qc_distortion,
        teichmuller_map,
    )
    from qcfem.errors import InputError, MeshError, QcfemError, SolverError
    from qcfem.geometry.intersections import self_intersections
    from qcfem.iteration.qc import QCIteration
    from qcfem.lsqc.boundary import PrescribedBoundary
    from qcfem.lsqc.problem import LSQCProblem
    from qcfem.lsqc.structure import (
        AngleStructure,
        EquiangularStructure,
        NativeStructure,
        ReferenceStructure,
        ValenceStructure,
    )
    from qcfem.mesh.io import merge_coincident_vertices, read_surface, write_surface
    from qcfem.mesh.surface import SurfaceMesh, create_surface_mesh, load
    from qcfem.options import IterationOptions, RemeshOptions, ReusePolicy, SolverOptions
    from qcfem.remeshing.driver import RemeshResult, remesh
    from qcfem.reports import MapReport, RemeshReport


def __getattr__(name: str) -> object:
    """Import a public name from its module on first use (PEP 562)."""
    module = _EXPORTS.get(name)
    if module is None:
        raise AttributeError(f"module 'qcfem' has no attribute {name!r}")
    value = getattr(importlib.import_module(module), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_EXPORTS))
