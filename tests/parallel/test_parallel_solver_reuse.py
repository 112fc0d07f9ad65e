"""The "reuse" solver strategy under MPI: the map of the direct path, and the same map
as a serial run.

Run under ``mpiexec -n 2 python -m mpi4py -m pytest -m parallel``.  The decisions
of the strategy (refactorise or not) depend only on Krylov iteration counts and
reduced norms, so they are the same on every rank.
"""

import sys
from pathlib import Path

import numpy as np
import pytest
from mpi4py import MPI
from petsc4py import PETSc

import qcfem
from qcfem import examples
from qcfem.lsqc.beltrami import mu_from_input
from qcfem.lsqc.boundary import PrescribedBoundary
from qcfem.lsqc.problem import LSQCProblem
from qcfem.options import SolverOptions

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "lsqc"))
from test_solver_reuse import run, smooth_mu  # noqa: E402  (40 QC iterations, tol = 0)

pytestmark = pytest.mark.parallel
WORLD = MPI.COMM_WORLD


def on_root(value) -> float:
    """A figure computed on rank 0, on every rank."""
    return WORLD.bcast(value if WORLD.rank == 0 else None, root=0)


def relative(a, b) -> float | None:
    if WORLD.rank != 0:
        return None
    return float(np.abs(a - b).max() / np.abs(b).max())


@pytest.mark.parametrize(
    ("case", "constraint"),
    [("cylinder", "none"), ("cylinder", "normal"), ("cylinder", "area"), ("torus", "normal")],
)
def test_parallel_reuse_gives_the_direct_map(case, constraint):
    """On 2 processes: reuse equals direct to 1e-8 and the serial reuse run to 1e-8."""
    reuse = run(case, constraint, "reuse", WORLD)
    direct = run(case, constraint, "direct", WORLD)
    serial = run(case, constraint, "reuse", MPI.COMM_SELF)
    assert on_root(relative(reuse.points, direct.points)) < 1e-8
    assert on_root(relative(reuse.points, serial.points)) < 1e-8
    stats = reuse.problem.timings.solver
    counts = (stats.solves, stats.factorisations, stats.krylov_iterations, stats.retries)
    assert WORLD.allgather(counts) == [counts] * WORLD.size  # collective decisions
    assert 1 <= stats.factorisations < stats.solves // 2
    assert direct.problem.timings.solver.factorisations == stats.solves


def test_parallel_mu_jump_refactorises():
    """A jump of mu on 2 processes: the reused factor fails, the solve refactorises
    (on every rank), and the map equals the direct solve's."""
    points, cells, target = examples.cylinder()
    surface = qcfem.create_surface_mesh(points, cells, WORLD)
    problem = LSQCProblem(
        surface, boundary=PrescribedBoundary(target=target if WORLD.rank == 0 else None)
    )
    direct = LSQCProblem(
        surface,
        boundary=PrescribedBoundary(target=target if WORLD.rank == 0 else None),
        solver=SolverOptions(method="direct"),
    )
    assert problem.system.A.getType() == PETSc.Mat.Type.MPIBAIJ
    assert problem.system.P.getType() == PETSc.Mat.Type.MPIAIJ
    stats = problem.timings.solver
    mu = smooth_mu(points, cells, 0.2)
    rng = np.random.default_rng(3)
    jump = 0.9 * rng.uniform(size=len(cells)) * np.exp(2j * np.pi * rng.uniform(size=len(cells)))
    for m in (mu, 1.02 * mu, jump):
        local = mu_from_input(surface, m if WORLD.rank == 0 else None)
        for p in (problem, direct):
            p.set_mu(local)
            p.solve()
        assert on_root(relative(problem.image(), direct.image())) < 1e-8
    assert (stats.factorisations, stats.retries) == (2, 1)
    assert WORLD.allgather(stats.krylov_iterations) == [stats.krylov_iterations] * WORLD.size
    problem.destroy()
    direct.destroy()


@pytest.mark.parametrize("constraint", ["none", "normal"])
def test_parallel_freed_factored_matrix_is_rebuilt(constraint, monkeypatch):
    """On 2 processes, with the factorised matrix freed after each factorisation (the
    size threshold lowered to 0): a jump of mu rebuilds it on every rank, and the maps
    equal the direct solve's."""
    from qcfem.lsqc import linear

    monkeypatch.setattr(linear, "FREE_FACTORED_MATRIX_MIN_UNKNOWNS", 0)
    points, cells, target = examples.cylinder()
    surface = qcfem.create_surface_mesh(points, cells, WORLD)
    target = target if WORLD.rank == 0 else None
    problem = LSQCProblem(
        surface, boundary=PrescribedBoundary(target=target), constraint=constraint
    )
    direct = LSQCProblem(
        surface,
        boundary=PrescribedBoundary(target=target),
        constraint=constraint,
        solver=SolverOptions(method="direct"),
    )
    stats = problem.timings.solver
    mu = smooth_mu(points, cells, 0.2)
    rng = np.random.default_rng(3)
    jump = 0.9 * rng.uniform(size=len(cells)) * np.exp(2j * np.pi * rng.uniform(size=len(cells)))
    for m in (mu, 1.02 * mu, jump, 1.01 * jump):
        local = mu_from_input(surface, m if WORLD.rank == 0 else None)
        for p in (problem, direct):
            p.set_mu(local)
            p.solve()
        assert on_root(relative(problem.image(), direct.image())) < 1e-8
        assert problem.system.P is None
    assert (stats.factorisations, stats.retries) == (2, 1)
    assert WORLD.allgather(stats.krylov_iterations) == [stats.krylov_iterations] * WORLD.size
    problem.destroy()
    direct.destroy()


@pytest.mark.parametrize("constraint", ["normal", "area"])
def test_parallel_nest_operator_equals_the_monolithic_matrix(constraint):
    """On 2 processes the constrained nest operator (QC block MPIBAIJ) multiplies the
    monolithic vectors as the factorised MPIAIJ matrix does: the index sets follow the
    monolithic layout of each process."""
    points, cells, target = examples.cylinder()
    surface = qcfem.create_surface_mesh(points, cells, WORLD)
    problem = LSQCProblem(
        surface,
        boundary=PrescribedBoundary(target=target if WORLD.rank == 0 else None),
        constraint=constraint,
    )
    system = problem.system
    assert system.A.getType() == PETSc.Mat.Type.NEST
    assert system.A.getNestSubMatrix(0, 0).getType() == PETSc.Mat.Type.MPIBAIJ
    local = mu_from_input(surface, smooth_mu(points, cells) if WORLD.rank == 0 else None)
    problem.set_mu(local)
    problem.solve()
    system.assemble()
    system._assemble_matrix(system.P)
    x, y, z = system.x.duplicate(), system.x.duplicate(), system.x.duplicate()
    x.setRandom()
    system.A.mult(x, y)
    system.P.mult(x, z)
    assert (y - z).norm() <= 1e-14 * z.norm()
    for obj in (x, y, z):
        obj.destroy()
    problem.destroy()
