"""The dolfinx surface mesh: input numbering, gathers, quadrilateral ordering."""

import dolfinx.fem
import numpy as np
import ufl
from mpi4py import MPI

import qcfem
from qcfem.examples import shapes


def test_cell_and_vertex_numbering_round_trip():
    """Per-cell and per-vertex data go to dolfinx's numbering and back unchanged."""
    points, cells = shapes.rectangle(7, 5, perturb=0.3, seed=2)
    rng = np.random.default_rng(0)
    perm = rng.permutation(cells.shape[0])
    cells = cells[perm]
    surface = qcfem.create_surface_mesh(points, cells)
    values = rng.standard_normal((cells.shape[0], 2))
    local = surface.local_cell_values(values)
    assert np.array_equal(surface.gather_cell_values(local), values)
    V = surface.p1_space((3,))
    f = dolfinx.fem.Function(V)
    f.interpolate(lambda x: x)
    assert np.abs(surface.gather_vertex_values(V, f.x.array) - points).max() < 1e-15
    # each local cell's geometry is the input cell's vertices, in the input order
    x = surface.local_cell_points()
    assert np.abs(x - points[cells[surface.cell_input_index]]).max() < 1e-15


def test_quadrilaterals_in_dolfinx_order():
    """Cyclic quads become dolfinx's tensor-product cells: dolfinx's area is the exact area
    of a perturbed planar quad grid (a bow-tie ordering would get it wrong)."""
    nx, ny = 6, 4
    x, y = np.meshgrid(np.linspace(0, 1, nx + 1), np.linspace(0, 1, ny + 1), indexing="xy")
    points = np.stack([x.ravel(), y.ravel(), np.zeros(x.size)], axis=1)
    interior = (x.ravel() > 0) & (x.ravel() < 1) & (y.ravel() > 0) & (y.ravel() < 1)
    points[interior, :2] += 0.04 * np.random.default_rng(1).uniform(-1, 1, (interior.sum(), 2))
    i, j = np.meshgrid(np.arange(nx), np.arange(ny), indexing="xy")
    v = (j * (nx + 1) + i).ravel()
    cells = np.stack([v, v + 1, v + nx + 2, v + nx + 1], axis=1)  # counterclockwise
    surface = qcfem.create_surface_mesh(points, cells, MPI.COMM_WORLD)
    area = surface.comm.allreduce(
        dolfinx.fem.assemble_scalar(dolfinx.fem.form(1.0 * ufl.dx(domain=surface.mesh))),
        op=MPI.SUM,
    )
    p = points[cells]
    shoelace = 0.5 * np.sum(
        p[:, :, 0] * np.roll(p[:, :, 1], -1, axis=1) - np.roll(p[:, :, 0], -1, axis=1) * p[:, :, 1]
    )
    assert abs(area - shoelace) < 1e-13
    assert abs(area - 1.0) < 1e-13
