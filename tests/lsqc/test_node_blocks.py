"""MUMPS's analysis on the graph of the mesh nodes (ICNTL(15), :mod:`qcfem.lsqc.linear`).

The normal constraint's system has four unknowns per vertex (three coordinates, one
multiplier) in two blocks; each vertex's four rows are given to MUMPS as one block,
so that its ordering works on the vertex graph.  The phase smoother's cell system
has two unknowns per cell, compressed the same way (``ICNTL(15) = -2``).  Both must
leave the solution as it was up to round-off.
"""

import numpy as np
import pytest
import scipy.sparse
from mpi4py import MPI

from qcfem import examples
from qcfem.api import as_surface
from qcfem.examples import shapes
from qcfem.iteration.phase import DiffusionPhaseSmoother
from qcfem.lsqc import linear
from qcfem.lsqc.boundary import PrescribedBoundary
from qcfem.lsqc.problem import LSQCProblem
from qcfem.lsqc.structure import ValenceStructure

pytestmark = pytest.mark.skipif(MPI.COMM_WORLD.size > 1, reason="serial test")


def torus_problem() -> LSQCProblem:
    points, cells = shapes.torus()
    surface = as_surface(points, cells, MPI.COMM_SELF)
    return LSQCProblem(surface, ValenceStructure(), constraint="normal")


def test_each_vertex_is_one_block_of_rows_with_one_sparsity_pattern():
    problem = torus_problem()
    with problem:
        system = problem.system
        assert system._compresses
        variables, pointers = system._node_blocks
        n = system._x.getSize()
        # a permutation of the rows 1..N, four to a block
        assert np.array_equal(np.sort(variables), np.arange(1, n + 1))
        assert np.array_equal(np.diff(pointers), np.full(n // 4, 4))
        # the four rows of a block are one vertex's: they see the same blocks (the
        # structure MUMPS compresses)
        indptr, indices, _ = system._P.getValuesCSR()
        block_of = np.empty(n, dtype=np.int64)
        block_of[variables - 1] = np.repeat(np.arange(n // 4), 4)
        rows = np.repeat(np.arange(n), np.diff(indptr))
        seen = scipy.sparse.csr_matrix(
            (np.ones(indices.size), (rows, block_of[indices])), shape=(n, n // 4)
        )
        seen.sum_duplicates()
        for b in range(n // 4):
            members = variables[4 * b : 4 * b + 4] - 1
            patterns = {tuple(seen[i].indices.tolist()) for i in members}
            assert len(patterns) == 1, f"block {b}: rows {members} see different vertices"


def test_the_compressed_analysis_gives_the_same_map(monkeypatch):
    def solve() -> tuple[np.ndarray, int]:
        problem = torus_problem()
        with problem:
            problem.set_mu(np.full(problem.surface.num_owned_cells, 0.2 + 0.1j))
            f = problem.solve().x.array.copy()
            F = problem.system._ksp.getPC().getFactorMatrix()
            return f, F.getMumpsIcntl(15)

    compressed, icntl = solve()
    assert icntl == 1
    monkeypatch.setattr(linear, "_node_blocks", lambda spaces: (False, None))
    plain, icntl_plain = solve()
    assert icntl_plain == 0
    assert np.abs(compressed - plain).max() <= 1e-10 * np.abs(plain).max()


def test_the_phase_system_is_compressed_by_cells():
    points, cells = shapes.torus()
    surface = as_surface(points, cells, MPI.COMM_SELF)
    frames = ValenceStructure().frames(surface)
    smoother = DiffusionPhaseSmoother(surface, frames.edge_theta, None, length=0.1)
    try:
        F = smoother.system._ksp.getPC().getFactorMatrix()
        assert F.getMumpsIcntl(15) == -2
        phase = smoother.smooth_phase(np.full(surface.mesh.topology.index_map(2).size_local, 1j))
        # a constant phase in a frame that turns is diffused, not kept, but stays a phase
        assert np.allclose(np.abs(phase), 1.0, rtol=0, atol=1e-12)
    finally:
        smoother.destroy()


def test_prescribed_coordinates_keep_the_blocks():
    points, cells, target = examples.cylinder(24, 8)
    surface = as_surface(points, cells, MPI.COMM_SELF)
    boundary = PrescribedBoundary(target=target)
    problem = LSQCProblem(surface, constraint="normal", boundary=boundary)
    with problem:
        problem.solve()
        assert problem.system._compresses
        assert problem.system._ksp.getPC().getFactorMatrix().getMumpsIcntl(15) == 1
