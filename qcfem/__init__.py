"""qcfem: quasiconformal and Teichmüller maps of surface meshes with FEniCSx.

The public API works with numpy arrays (points and cells in your order) or
with dolfinx objects through :class:`qcfem.SurfaceMesh`::

    import qcfem
    surface = qcfem.load("face.obj")               # validated, distributed
    result = qcfem.lsqc_map(surface, mu=mu)        # least-squares QC map
    result.points, result.mu                       # numpy, input order
"""

try:  # the PyPI wheel sets up PETSc/MPI; a conda-forge dolfinx needs nothing
    import dolfinx_solver  # noqa: F401
except ImportError:  # pragma: no cover
    pass

__version__ = "0.1.0"

from qcfem.api import (  # noqa: E402
    MapResult,
    as_surface,
    beltrami_coefficient,
    lsqc_map,
    qc_distortion,
    teichmuller_map,
)
from qcfem.errors import InputError, MeshError, QcfemError, SolverError  # noqa: E402
from qcfem.io import read_surface, write_surface  # noqa: E402
from qcfem.iteration import QCIteration  # noqa: E402
from qcfem.mesh import SurfaceMesh, create_surface_mesh, load  # noqa: E402
from qcfem.problem import LSQCProblem  # noqa: E402
from qcfem.structure import (  # noqa: E402
    AngleStructure,
    EquiangularStructure,
    NativeStructure,
    ReferenceStructure,
    ValenceStructure,
)

__all__ = [
    "AngleStructure",
    "EquiangularStructure",
    "InputError",
    "LSQCProblem",
    "MapResult",
    "MeshError",
    "NativeStructure",
    "QCIteration",
    "QcfemError",
    "ReferenceStructure",
    "SolverError",
    "SurfaceMesh",
    "ValenceStructure",
    "__version__",
    "as_surface",
    "beltrami_coefficient",
    "create_surface_mesh",
    "load",
    "lsqc_map",
    "qc_distortion",
    "read_surface",
    "teichmuller_map",
    "write_surface",
]
