"""A distributed dolfinx mesh in, dolfinx Functions out (qcfem.fenicsx), serially.

The same comparison runs under ``mpiexec`` in ``tests/parallel/test_parallel_fenicsx.py``.
"""

import dolfinx.fem
import dolfinx.mesh
import numpy as np
import pytest
from fenicsx_cases import assert_same_figures, compare_reports, compare_with_numpy_path, lifted
from mpi4py import MPI

import qcfem
from qcfem import fenicsx
from qcfem.examples import gmsh_shapes, shapes
from qcfem.mesh.surface import coordinate_element


@pytest.fixture(scope="module")
def cylinder():
    return gmsh_shapes.dolfinx_mesh("cylinder", 0.25, MPI.COMM_WORLD)


@pytest.mark.parametrize("quads", [False, True], ids=["triangles", "quadrilaterals"])
def test_equals_the_numpy_path(quads):
    """gmsh cylinder, lifted top: the Functions equal the numpy API's arrays."""
    diff = MPI.COMM_WORLD.bcast(compare_with_numpy_path(quads=quads))  # rank 0 compares
    assert diff["iterations"] == (6, 6) and diff["stop"] == ("max_iter", "max_iter")
    for key in ("map", "mu_abs", "mu", "K"):
        assert diff[key] < 1e-10, (key, diff[key])


@pytest.mark.parametrize(
    ("case", "quads"),
    [("cylinder", False), ("cylinder", True), ("mirror", False)],
    ids=["cylinder", "cylinder-quads", "mirror"],
)
def test_report_equals_the_numpy_apis(case, quads):
    """``result.report`` is the numpy API's MapReport with the same figures, computed
    without an input copy on rank 0 (the mirror: every cell folds, |mu| = 3, half the
    image off the square)."""
    found = MPI.COMM_WORLD.bcast(compare_reports(case, quads=quads))
    assert_same_figures(found)
    if case == "mirror":
        ours = found["ours"]
        assert ours["folds"] == 512 and ours["fold_cells"] == list(range(100))
        assert ours["max_deviation"] == pytest.approx(0.5 / np.sqrt(2.0), rel=1e-12)
        assert ours["area_ratio"] == pytest.approx(0.5, rel=1e-12)


def test_report_summary_and_dict(cylinder):
    """The report of an LSQC map of a dolfinx mesh: no iteration fields; its summary line."""
    r = fenicsx.lsqc_map_functions(cylinder, boundary=lifted)
    assert isinstance(r.report, qcfem.reports.MapReport)
    figures = r.report.as_dict()
    assert figures["method"] == "lsqc" and "iterations" not in figures
    assert figures["processes"] == MPI.COMM_WORLD.size and figures["seconds"] > 0
    assert figures["cells"] == cylinder.topology.index_map(2).size_global
    line = r.report.summary("cylinder", "out.vtu")
    assert line.startswith("lsqc map of cylinder:") and "0 folds" in line


def test_functions_and_names(cylinder):
    """The Functions live on the user's mesh, with their names, spaces and relations."""
    r = fenicsx.teichmuller_map_functions(cylinder, boundary=lifted, max_iter=4, tol=0)
    for name in ("map", "displacement", "mu", "mu_abs", "K", "stretch"):
        u = getattr(r, name)
        assert u.name == name and u.function_space.mesh is cylinder
    assert r.map.function_space.element.basix_element.degree == 1
    assert r.mu.x.array.size == 2 * r.mu_abs.x.array.size
    mu = r.mu.x.array.reshape(-1, 2)
    assert np.allclose(r.mu_abs.x.array, np.hypot(mu[:, 0], mu[:, 1]), atol=1e-14)
    a = r.mu_abs.x.array
    assert np.allclose(r.K.x.array, (1 + a) / (1 - a))
    x = r.problem.x.x.array
    assert np.allclose(r.displacement.x.array, r.map.x.array - x)
    assert len(r.history) == 4 and r.stop_reason == "max_iter"
    # LSQC with the returned iterate's coefficient gives the map back
    again = fenicsx.lsqc_map_functions(cylinder, boundary=lifted, mu=r.problem.mu)
    assert np.abs(again.map.x.array - r.map.x.array).max() < 1e-9


def test_identity_and_boundary_function(cylinder):
    """No boundary data: the identity (|mu| = 0, K = 1); a Function works as a callable."""
    r = fenicsx.lsqc_map_functions(cylinder)
    assert np.abs(r.displacement.x.array).max() < 1e-12
    assert np.abs(r.mu_abs.x.array).max() < 1e-12 and np.allclose(r.K.x.array, 1)
    g = dolfinx.fem.Function(dolfinx.fem.functionspace(cylinder, ("Lagrange", 1, (3,))))
    g.interpolate(lifted)
    by_function = fenicsx.lsqc_map_functions(cylinder, boundary=g)
    by_callable = fenicsx.lsqc_map_functions(cylinder, boundary=lifted)
    assert np.abs(by_function.map.x.array - by_callable.map.x.array).max() < 1e-12


def test_fixed_marker(cylinder):
    """``fixed`` marks prescribed vertices: fixing only the bottom circle and one top
    vertex's z keeps the bottom and moves nothing else by force."""
    bottom = fenicsx.lsqc_map_functions(
        cylinder, boundary=lifted, fixed=lambda x: np.isclose(x[2], 0.0), constraint="normal"
    )
    x = bottom.problem.x.x.array.reshape(-1, 3)
    low = np.isclose(x[:, 2], 0.0)
    assert np.abs(bottom.map.x.array.reshape(-1, 3)[low] - x[low]).max() < 1e-12
    with pytest.raises(qcfem.InputError, match=r"shape \(N,\) or \(3, N\)"):
        fenicsx.lsqc_map_functions(cylinder, fixed=lambda x: np.zeros((2, x.shape[1]), bool))


def test_closed_surface_with_normal_constraint():
    """A gmsh sphere (closed): nothing prescribed, so a constraint is needed."""
    sphere = gmsh_shapes.dolfinx_mesh("sphere", 0.3, MPI.COMM_WORLD)
    surface = fenicsx.surface_from_mesh(sphere)
    assert surface.is_closed and fenicsx.boundary_edges(surface.mesh).size == 0
    with pytest.raises(qcfem.InputError, match="choose a constraint"):
        fenicsx.lsqc_map_functions(surface)
    r = fenicsx.lsqc_map_functions(surface, constraint="normal")
    assert np.abs(r.mu_abs.x.array).max() < 1e-6


def test_topology_of_a_dolfinx_mesh():
    """The summary of a dolfinx mesh has the topology its arrays have: a gmsh sphere
    (one component, genus 0, no boundary), a torus and a sphere apart (two components:
    no genus), a rectangle (one boundary loop, a disk)."""
    sphere = fenicsx.surface_from_mesh(gmsh_shapes.dolfinx_mesh("sphere", 0.3, MPI.COMM_WORLD))
    assert sphere.summary["components"] == 1 and sphere.summary["genus"] == 0
    assert sphere.summary["boundary_loops"] == 0 and sphere.summary["euler_characteristic"] == 2
    torus_points, torus_cells = shapes.torus(16, 8)
    ball_points, ball_cells = shapes.icosphere(1)[:2]
    points = np.vstack([torus_points, ball_points + [4.0, 0.0, 0.0]])
    cells = np.vstack([torus_cells, ball_cells + len(torus_points)])
    both = fenicsx.surface_from_mesh(_mesh(points, cells, "shared_facet")).summary
    assert both["components"] == 2 and both["euler_characteristic"] == 2
    assert both["genus"] is None and both["boundary_loops"] == 0
    points, cells = shapes.rectangle(4, 3)
    disk = fenicsx.surface_from_mesh(_mesh(points, cells, "shared_facet")).summary
    assert (disk["components"], disk["boundary_loops"], disk["genus"]) == (1, 1, 0)


def test_meshes_qcfem_cannot_use():
    """Planar (gdim 2), unghosted (in parallel) and inconsistently oriented meshes: one
    clear InputError on every rank."""
    comm = MPI.COMM_WORLD
    plain = dolfinx.mesh.create_unit_square(comm, 4, 4)
    with pytest.raises(qcfem.InputError, match="geometric dimension 3"):
        fenicsx.surface_from_mesh(plain)
    points, cells = shapes.rectangle(4, 4)
    if comm.size == 1:  # serially nothing is shared, so no ghosts are needed
        assert not fenicsx.surface_from_mesh(_mesh(points, cells, "none")).is_closed
    else:
        with pytest.raises(qcfem.InputError, match="not ghosted across shared edges"):
            fenicsx.surface_from_mesh(_mesh(points, cells, "none"))
    flipped = cells.copy()
    flipped[0] = flipped[0, ::-1]
    with pytest.raises(qcfem.InputError, match=r"not consistently oriented.*\(cells \d"):
        fenicsx.surface_from_mesh(_mesh(points, flipped, "shared_facet"))
    # a needle (area / longest edge^2 = 1e-9: NaN in UFL's sqrt(det(J^T J))) and a
    # mesh too large for double precision
    needle = points.copy()
    a, b, c = cells[5]
    needle[c] = needle[a] + 0.4 * (needle[b] - needle[a]) + [0.0, 0.0, 1e-9]
    with pytest.raises(qcfem.InputError, match=r"needle-thin.*\(cells \d"):
        fenicsx.surface_from_mesh(_mesh(needle, cells, "shared_facet"))
    with pytest.raises(qcfem.InputError, match="scale the mesh"):
        fenicsx.surface_from_mesh(_mesh(points * 1e100, cells, "shared_facet"))


def test_quadrilateral_orientation():
    """A quad grid (dolfinx's tensor order) is accepted; one mirrored cell is refused."""
    x, y = np.meshgrid(np.linspace(0, 1, 5), np.linspace(0, 1, 5))
    points = np.stack([x.ravel(), y.ravel(), np.zeros(x.size)], axis=1)
    i, j = np.meshgrid(np.arange(4), np.arange(4))
    a = (j * 5 + i).ravel()
    cells = np.stack([a, a + 1, a + 5, a + 6], axis=1)  # tensor order (a, b, d, c)
    surface = fenicsx.surface_from_mesh(_mesh(points, cells, "shared_facet"))
    assert surface.cell_type == "quadrilateral" and not surface.is_closed
    mirrored = cells.copy()
    mirrored[5] = mirrored[5, [1, 0, 3, 2]]  # the same cell traversed the other way
    with pytest.raises(qcfem.InputError, match="not consistently oriented"):
        fenicsx.surface_from_mesh(_mesh(points, mirrored, "shared_facet"))


def _mesh(points: np.ndarray, cells: np.ndarray, ghost_mode: str) -> dolfinx.mesh.Mesh:
    """A dolfinx mesh of rank-0 arrays (triangles or tensor-order quads), given ghost mode."""
    rank0 = MPI.COMM_WORLD.rank == 0
    k = cells.shape[1]
    return dolfinx.mesh.create_mesh(
        MPI.COMM_WORLD,
        cells if rank0 else np.zeros((0, k), np.int64),
        coordinate_element("triangle" if k == 3 else "quadrilateral"),
        points if rank0 else np.zeros((0, 3)),
        dolfinx.mesh.create_cell_partitioner(getattr(dolfinx.mesh.GhostMode, ghost_mode), 2),
    )


def test_mu0_and_history_file(cylinder, tmp_path):
    """``mu0`` starts the iteration; a history file is written.

    Started from the coefficient the returned map was solved for, the first
    solve gives that map back.
    """
    first = fenicsx.teichmuller_map_functions(cylinder, boundary=lifted, max_iter=8, tol=0)
    path = tmp_path / "run.xdmf"
    again = fenicsx.teichmuller_map_functions(
        cylinder, boundary=lifted, max_iter=1, tol=0, mu0=first.problem.mu, history_file=path
    )
    assert np.abs(again.map.x.array - first.map.x.array).max() < 1e-9 * np.ptp(cylinder.geometry.x)
    assert path.exists() and path.with_suffix(".h5").exists()
