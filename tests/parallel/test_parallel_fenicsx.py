"""qcfem.fenicsx under MPI: a distributed gmsh-built dolfinx mesh in, Functions out.

Run under ``mpiexec -n 2 python -m mpi4py -m pytest -m parallel``.  The
dolfinx path uses the mesh as dolfinx distributed it (nothing on rank 0);
its Functions equal the numpy API's result for the same mesh and boundary
data, itself the serial result up to solver round-off.
"""

import numpy as np
import pytest
from fenicsx_cases import (
    assert_same_figures,
    compare_reports,
    compare_with_numpy_path,
    gathered,
    gathered_map,
    lifted,
)
from mpi4py import MPI

from qcfem import fenicsx
from qcfem.examples import gmsh_shapes

pytestmark = pytest.mark.parallel
WORLD = MPI.COMM_WORLD


@pytest.mark.parametrize("quads", [False, True], ids=["triangles", "quadrilaterals"])
@pytest.mark.parametrize("ghosted", [True, False], ids=["ghosted", "unghosted"])
def test_equals_the_numpy_path(ghosted, quads):
    """Ghosted mesh: used as it is; unghosted (dolfinx's default): solved on a ghosted
    copy, the Functions sent back to the user's mesh."""
    diff = WORLD.bcast(compare_with_numpy_path(ghosted=ghosted, quads=quads), root=0)
    assert diff["iterations"] == (6, 6) and diff["stop"] == ("max_iter", "max_iter")
    for key in ("map", "mu_abs", "mu", "K"):
        assert diff[key] < 1e-9, (key, diff[key])


@pytest.mark.parametrize(
    ("case", "quads"),
    [("cylinder", False), ("cylinder", True), ("mirror", False)],
    ids=["cylinder", "cylinder-quads", "mirror"],
)
@pytest.mark.parametrize("ghosted", [True, False], ids=["ghosted", "unghosted"])
def test_report_equals_the_serial_one(case, quads, ghosted):
    """``result.report`` under mpiexec has the figures of the serial numpy API's report
    (MPI reductions, nothing gathered on rank 0; the mirror's image lies over cells of
    the other rank, so its deviation needs them)."""
    found = WORLD.bcast(compare_reports(case, ghosted=ghosted, quads=quads), root=0)
    assert_same_figures(found)
    assert found["ours"]["processes"] == WORLD.size and found["serial"]["processes"] == 1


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


def test_unghosted_mesh_gets_functions_on_it():
    """An unghosted mesh: the Functions are on it; boundary data and mu given as Functions
    of it reach the ghosted copy (the LSQC map equals the numpy path's)."""
    import dolfinx.fem

    import qcfem

    mesh = gmsh_shapes.dolfinx_mesh("cylinder", 0.25, WORLD, ghosted=False)
    assert not fenicsx.is_ghosted(mesh)
    g = dolfinx.fem.Function(dolfinx.fem.functionspace(mesh, ("Lagrange", 1, (3,))))
    g.interpolate(lifted)
    mu = dolfinx.fem.Function(dolfinx.fem.functionspace(mesh, ("DG", 0, (2,))))
    mu.x.array[:] = np.tile([0.2, 0.1], mu.x.array.size // 2)
    r = fenicsx.lsqc_map_functions(mesh, boundary=g, mu=mu)
    for name in ("map", "displacement", "mu", "mu_abs", "K", "stretch"):
        assert getattr(r, name).function_space.mesh is mesh
    assert r.problem.surface.mesh is not mesh
    x = dolfinx.fem.Function(r.map.function_space)
    x.interpolate(lambda p: p)
    assert np.allclose(r.displacement.x.array, r.map.x.array - x.x.array, atol=1e-12)
    points, cells = gathered(mesh)
    m = None if points is None else np.full(len(cells), 0.2 + 0.1j)
    target = None if points is None else lifted(points.T).T
    reference = qcfem.lsqc_map(points, cells, mu=m, target=target)
    image = gathered_map(r)
    if WORLD.rank == 0:
        assert np.abs(image - reference.points).max() < 1e-9


@pytest.mark.parametrize("name", ["kitten-femus.off", "gpp-eight.open.off"])
def test_dolfinx_mesh_has_the_topology_and_remesh_of_its_arrays(name):
    """A dolfinx mesh's components, Euler characteristic, boundary loops and genus,
    measured over the ranks, are those of its arrays (before it had none of them, so
    a torus got a disk's smoothing stages: ``kitten-femus`` remeshed to 6.00 degrees
    and 0.57% below 30 against its arrays' 5.96 and 0.43%), and its remesh is theirs."""
    import qcfem
    from qcfem.examples import data_mesh
    from qcfem.mesh.surface import create_surface_mesh

    data = qcfem.read_surface(data_mesh(name))
    arrays = create_surface_mesh(data.points, data.cells, MPI.COMM_SELF)
    mesh = create_surface_mesh(
        data.points if WORLD.rank == 0 else None, data.cells if WORLD.rank == 0 else None, WORLD
    ).mesh
    summary = fenicsx.surface_from_mesh(mesh).summary
    for key in ("components", "euler_characteristic", "boundary_loops", "genus"):
        assert summary[key] == arrays.summary[key], key
    ser = qcfem.remesh(data.points, data.cells, comm=MPI.COMM_SELF).report
    par = qcfem.remesh(mesh).report
    for key in ("output_min_angle_deg", "output_share_below_30_deg"):
        assert par[key] == pytest.approx(ser[key], rel=1e-8), key
    assert par["iterations"] == ser["iterations"]
    assert par["best_iteration"] == ser["best_iteration"]
