"""qcfem.fenicsx under MPI: a distributed gmsh-built dolfinx mesh in, Functions out.

Run under ``mpiexec -n 2 python -m mpi4py -m pytest -m parallel``.  The
dolfinx path uses the mesh as dolfinx distributed it (nothing on rank 0);
its Functions equal the numpy API's result for the same mesh and boundary
data, itself the serial result up to solver round-off.
"""

import numpy as np
import pytest
from fenicsx_cases import compare_with_numpy_path, lifted
from mpi4py import MPI

from qcfem import fenicsx, gmsh_shapes

pytestmark = pytest.mark.parallel
WORLD = MPI.COMM_WORLD


def test_equals_the_numpy_path():
    diff = WORLD.bcast(compare_with_numpy_path(), root=0)
    assert diff["iterations"] == (6, 6) and diff["stop"] == ("max_iter", "max_iter")
    for key in ("map", "mu_abs", "mu", "K"):
        assert diff[key] < 1e-9, (key, diff[key])


def test_mesh_is_distributed_and_used_as_is():
    """Every rank owns cells; the Functions are on the user's mesh; no rank holds it all."""
    mesh = gmsh_shapes.dolfinx_mesh("cylinder", 0.25, WORLD)
    owned = mesh.topology.index_map(2).size_local
    assert min(WORLD.allgather(owned)) > 0
    assert owned < mesh.topology.index_map(2).size_global
    r = fenicsx.teichmuller_map_functions(mesh, boundary=lifted, max_iter=3, tol=0)
    assert r.map.function_space.mesh is mesh and r.problem.surface.source is None
    total = WORLD.allreduce(float(r.mu_abs.x.array[:owned].sum()), op=MPI.SUM)
    assert np.isfinite(total) and total > 0
