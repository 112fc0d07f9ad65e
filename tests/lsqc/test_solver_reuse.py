"""The "reuse" solver strategy (qcfem.lsqc.linear): the last MUMPS factor as a preconditioner.

The QC Iteration (paper, Algorithm 2) solved with a reused factor must give the
map of the direct path (a refactorisation on every solve) to 1e-8 relative
over 40 iterations, without and with each constraint (Sections 4.1-4.2), and
refactorise when the Krylov method stops converging quickly.
"""

import json

import numpy as np
import pytest
from mpi4py import MPI
from petsc4py import PETSc

import qcfem
from qcfem import examples
from qcfem.cli import main
from qcfem.examples import shapes
from qcfem.lsqc.beltrami import mu_from_input
from qcfem.lsqc.boundary import PrescribedBoundary
from qcfem.lsqc.linear import krylov_type
from qcfem.lsqc.problem import LSQCProblem
from qcfem.options import ReusePolicy, SolverOptions

CONSTRAINTS = ("none", "normal", "area")


def relative(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.abs(a - b).max() / np.abs(b).max())


def smooth_mu(points: np.ndarray, cells: np.ndarray, modulus: float = 0.3) -> np.ndarray:
    """A smooth coefficient of the cell centroids, ``|mu| <= modulus``."""
    c = points[cells].mean(axis=1)
    return modulus * np.sin(2 * c[:, 0] + c[:, 2]) * np.exp(1j * (c[:, 1] + 0.5 * c[:, 2]))


def run(case: str, constraint: str, solver: str, comm=MPI.COMM_WORLD) -> qcfem.MapResult:
    """40 QC iterations (tol = 0) of the lifted cylinder, or of a closed torus from a mu0.

    The README cylinder (1536 cells) is still moving at iteration 40.  A coarser
    one (640 cells) reaches its fixed point by iteration 30, where the
    line-search step ``<P, R> / |P|^2`` is a ratio of two vanishing numbers: it
    amplifies any difference of the solves (1e-11 becomes 1e-6 of the map at
    iteration 34), whichever solver makes it.
    """
    if case == "cylinder":
        points, cells, target = examples.cylinder()
        return qcfem.teichmuller_map(
            points,
            cells,
            target=target,
            constraint=constraint,
            max_iter=40,
            tol=0.0,
            solver=SolverOptions(method=solver),
            comm=comm,
        )
    points, cells = shapes.torus()
    return qcfem.teichmuller_map(
        points,
        cells,
        constraint=constraint,
        mu0=smooth_mu(points, cells),
        max_iter=40,
        tol=0.0,
        solver=SolverOptions(method=solver),
        comm=comm,
    )


@pytest.mark.parametrize(
    ("case", "constraint"),
    [("cylinder", c) for c in CONSTRAINTS] + [("torus", "normal"), ("torus", "area")],
)
def test_reuse_gives_the_direct_map(case, constraint):
    """40 iterations: the same map and mu as refactorising every solve, with far
    fewer factorisations; the Krylov method is CG without and FGMRES with a constraint."""
    direct = run(case, constraint, "direct")
    reuse = run(case, constraint, "reuse")
    assert reuse.report["iterations"] == direct.report["iterations"] == 40
    assert relative(reuse.points, direct.points) < 1e-8
    # mu is a derivative of the map: its differences are larger by about 1 / h
    assert np.abs(reuse.mu - direct.mu).max() < 1e-7
    d, r = direct.problem.timings.solver, reuse.problem.timings.solver
    assert d.solves == d.factorisations >= 40
    assert d.krylov_iterations == 0
    assert r.solves == d.solves
    assert 1 <= r.factorisations < r.solves // 2
    assert r.krylov_iterations >= r.solves
    ksp = reuse.problem.system.ksp
    assert ksp.getType() == krylov_type(constraint != "none")
    assert ksp.getType() == ("cg" if constraint == "none" else "fgmres")
    assert direct.problem.system.ksp.getType() == "preonly"


def cylinder_problem(
    solver: str, *, constraint: str = "none", **options: object
) -> tuple[LSQCProblem, np.ndarray, np.ndarray]:
    points, cells, target = examples.cylinder(32, 10)
    surface = qcfem.create_surface_mesh(points, cells)
    problem = LSQCProblem(
        surface,
        boundary=PrescribedBoundary(target=target),
        constraint=constraint,
        solver=SolverOptions(method=solver, **options),
    )
    return problem, points, cells


def solve_for(problem: LSQCProblem, mu: np.ndarray) -> np.ndarray:
    problem.set_mu(mu_from_input(problem.surface, mu))
    problem.solve()
    return problem.image()


def test_mu_jump_refactorises_and_is_right():
    """A small change of mu reuses the factor; a jump to a very different mu makes the
    reused factor fail (the Krylov method does not converge in max_iterations), so the
    solve refactorises at once; each map equals the direct solve's."""
    problem, points, cells = cylinder_problem("reuse")
    direct, _, _ = cylinder_problem("direct")
    stats = problem.timings.solver
    assert problem.system.reusing
    mu = smooth_mu(points, cells, 0.2)
    rng = np.random.default_rng(3)
    jump = 0.9 * rng.uniform(size=len(cells)) * np.exp(2j * np.pi * rng.uniform(size=len(cells)))
    expected = []
    for m in (mu, 1.02 * mu, jump):
        expected.append(solve_for(direct, m))
    solve_for(problem, mu)
    assert (stats.factorisations, stats.retries) == (1, 0)

    got = solve_for(problem, 1.02 * mu)  # the old factor is a good preconditioner
    assert (stats.factorisations, stats.retries) == (1, 0)
    assert 1 <= problem.system.ksp.getIterationNumber() <= ReusePolicy().refactor_after
    assert relative(got, expected[1]) < 1e-8

    its = stats.krylov_iterations
    got = solve_for(problem, jump)
    assert (stats.factorisations, stats.retries) == (2, 1)
    # the abandoned attempt used every allowed iteration, the refactorised one converged at once
    assert stats.krylov_iterations - its == ReusePolicy().max_iterations + 1
    assert relative(got, expected[2]) < 1e-8
    assert problem.system.relative_residual() < 1e-10
    problem.destroy()
    direct.destroy()


def test_many_iterations_refactorise_the_next_solve():
    """A solve that converges with more than refactor_after iterations makes the next
    solve refactorise (and converge in one iteration)."""
    policy = ReusePolicy(refactor_after=1, max_iterations=50)
    problem, points, cells = cylinder_problem("reuse", reuse=policy)
    direct, _, _ = cylinder_problem("direct")
    stats = problem.timings.solver
    mu = smooth_mu(points, cells, 0.2)
    solve_for(problem, mu)
    got = solve_for(problem, 1.5 * mu)
    its = problem.system.ksp.getIterationNumber()
    assert its > 1
    assert (stats.factorisations, stats.retries) == (1, 0)
    assert relative(got, solve_for(direct, 1.5 * mu)) < 1e-8
    got = solve_for(problem, 1.6 * mu)
    assert (stats.factorisations, stats.retries) == (2, 0)
    assert problem.system.ksp.getIterationNumber() == 1
    assert relative(got, solve_for(direct, 1.6 * mu)) < 1e-8
    problem.destroy()
    direct.destroy()


@pytest.mark.parametrize("constraint", CONSTRAINTS)
def test_loose_tolerance_stays_within_the_residual_check(constraint):
    """A Krylov tolerance far above the residual check (rtol 0.5 of the identity's
    residual) is capped at a tenth of it: every solve with a reused factor converges
    below 1e-7 |b| without a retry, and the map is within that of the direct one."""
    points, cells, target = examples.cylinder(32, 10)
    mu = smooth_mu(points, cells, 0.2)
    maps, systems = [], []
    for solver, policy in (("reuse", ReusePolicy(rtol=0.5)), ("direct", None)):
        problem = LSQCProblem(
            qcfem.create_surface_mesh(points, cells),
            boundary=PrescribedBoundary(target=target),
            constraint=constraint,
            solver=SolverOptions(method=solver, reuse=policy or ReusePolicy()),
        )
        solve_for(problem, mu)
        maps.append(solve_for(problem, 1.3 * mu))
        systems.append(problem)
    reuse = systems[0]
    stats = reuse.timings.solver
    assert (stats.factorisations, stats.retries) == (1, 0)
    assert reuse.system.ksp.getIterationNumber() >= 1  # not solved by the warm start alone
    assert 1e-12 < reuse.system.relative_residual() <= 1e-7
    assert relative(maps[0], maps[1]) < 1e-5
    for problem in systems:
        problem.destroy()


def operator_difference(system) -> float:
    """``|A x - P x| / |P x|`` for a random ``x``: the Krylov operator against the
    factorised matrix."""
    x, y, z = system.x.duplicate(), system.x.duplicate(), system.x.duplicate()
    x.setRandom()
    system.A.mult(x, y)
    system.P.mult(x, z)
    err = (y - z).norm() / z.norm()
    for obj in (x, y, z):
        obj.destroy()
    return err


def test_matrices_of_the_strategies():
    """Reuse without a constraint: the Krylov operator is BAIJ (block size 3), the
    factorised matrix AIJ with the same entries; direct and constrained: one matrix."""
    problem, points, cells = cylinder_problem("reuse")
    system = problem.system
    assert system.A.getType() == PETSc.Mat.Type.SEQBAIJ and system.A.getBlockSize() == 3
    assert system.P.getType() == PETSc.Mat.Type.SEQAIJ
    solve_for(problem, smooth_mu(points, cells))
    assert operator_difference(system) <= 1e-14
    assert system.ksp.getOperators()[0].handle == system.A.handle
    assert system.ksp.getOperators()[1].handle == system.P.handle
    problem.destroy()
    direct, _, _ = cylinder_problem("direct")
    assert direct.system.P is direct.system.A
    assert direct.system.A.getType() == PETSc.Mat.Type.SEQAIJ
    direct.destroy()


@pytest.mark.parametrize("constraint", ["normal", "area"])
def test_constrained_operator_is_a_nest(constraint):
    """Reuse with a constraint: the Krylov operator is a nest whose QC block is BAIJ
    (assembled each iteration) and whose constraint blocks come from the first assembly;
    it equals the factorised monolithic AIJ matrix after every reassembly."""
    problem, points, cells = cylinder_problem("reuse", constraint=constraint)
    system = problem.system
    assert system.A.getType() == PETSc.Mat.Type.NEST
    assert system.P.getType() == PETSc.Mat.Type.SEQAIJ
    qc_block = system.A.getNestSubMatrix(0, 0)
    assert qc_block.getType() == PETSc.Mat.Type.SEQBAIJ and qc_block.getBlockSize() == 3
    # the system is symmetric: the block below the diagonal is a view of the one above
    assert system.A.getNestSubMatrix(1, 0).getType() == PETSc.Mat.Type.TRANSPOSE
    assert system.A.getNestSubMatrix(0, 1).getType() == PETSc.Mat.Type.SEQAIJ
    direct, _, _ = cylinder_problem("direct", constraint=constraint)
    for modulus in (0.2, 0.25, 0.5):
        mu = smooth_mu(points, cells, modulus)
        got = solve_for(problem, mu)
        assert relative(got, solve_for(direct, mu)) < 1e-8
        system.assemble()  # the next solve would reuse the factor: P is behind A
        system._assemble_matrix(system.P)
        assert operator_difference(system) < 1e-14
    assert problem.timings.solver.factorisations < problem.timings.solver.solves
    problem.destroy()
    direct.destroy()


@pytest.mark.parametrize("constraint", ["none", "normal"])
def test_large_systems_get_a_compressed_factor(constraint, monkeypatch):
    """From BLR_MIN_UNKNOWNS unknowns (here lowered to 0) the reused factor is MUMPS's
    block low-rank one (ICNTL(35) = 2); the maps still equal the direct solve's, which
    keeps the full factor."""
    from qcfem.lsqc import linear

    monkeypatch.setattr(linear, "BLR_MIN_UNKNOWNS", 0)
    problem, points, cells = cylinder_problem("reuse", constraint=constraint)
    direct, _, _ = cylinder_problem("direct", constraint=constraint)
    for modulus in (0.2, 0.25):
        mu = smooth_mu(points, cells, modulus)
        assert relative(solve_for(problem, mu), solve_for(direct, mu)) < 1e-8
    factor = problem.system.ksp.getPC().getFactorMatrix()
    assert factor.getMumpsIcntl(35) == 2
    assert factor.getMumpsCntl(7) == pytest.approx(1e-8)
    assert direct.system.ksp.getPC().getFactorMatrix().getMumpsIcntl(35) == 0
    problem.destroy()
    direct.destroy()


@pytest.mark.parametrize("constraint", CONSTRAINTS)
def test_released_factor_is_rebuilt_with_the_same_options(constraint, monkeypatch):
    """``release`` frees the factor (and the Krylov vectors); the next solve factorises
    again, with this system's MUMPS options (BLR here, null-pivot detection), and gives
    the map of a system that never released."""
    from qcfem.lsqc import linear

    monkeypatch.setattr(linear, "BLR_MIN_UNKNOWNS", 0)
    problem, points, cells = cylinder_problem("reuse", constraint=constraint)
    kept, _, _ = cylinder_problem("reuse", constraint=constraint)
    stats = problem.timings.solver
    mu = smooth_mu(points, cells, 0.2)
    solve_for(problem, mu)
    solve_for(kept, mu)
    assert stats.factorisations == 1
    problem.system.release()
    for m in (1.05 * mu, 1.1 * mu):
        assert relative(solve_for(problem, m), solve_for(kept, m)) < 1e-8
    assert stats.factorisations == 2
    factor = problem.system.ksp.getPC().getFactorMatrix()
    assert (factor.getMumpsIcntl(35), factor.getMumpsIcntl(24)) == (2, 1)
    assert not any(PETSc.Options().hasName(problem.system.ksp.getOptionsPrefix() + k) for k in
                   ("mat_mumps_icntl_35", "mat_mumps_icntl_24"))  # fmt: skip
    problem.destroy()
    kept.destroy()


@pytest.mark.parametrize("constraint", CONSTRAINTS)
def test_freed_factored_matrix_is_rebuilt_for_a_refactorisation(constraint, monkeypatch):
    """From FREE_FACTORED_MATRIX_MIN_UNKNOWNS (here 0) the factorised matrix is freed
    after each factorisation and made again when a jump of mu needs a new factor; the
    maps equal the direct solve's, and the new factor has this system's options."""
    from qcfem.lsqc import linear

    monkeypatch.setattr(linear, "FREE_FACTORED_MATRIX_MIN_UNKNOWNS", 0)
    problem, points, cells = cylinder_problem("reuse", constraint=constraint)
    direct, _, _ = cylinder_problem("direct", constraint=constraint)
    system, stats = problem.system, problem.timings.solver
    assert system.frees_factored_matrix and not direct.system.frees_factored_matrix
    mu = smooth_mu(points, cells, 0.2)
    rng = np.random.default_rng(3)
    jump = 0.9 * rng.uniform(size=len(cells)) * np.exp(2j * np.pi * rng.uniform(size=len(cells)))
    for m, factorisations in ((mu, 1), (1.02 * mu, 1), (jump, 2), (1.01 * jump, 2)):
        assert relative(solve_for(problem, m), solve_for(direct, m)) < 1e-8
        assert stats.factorisations == factorisations
        assert system.P is None  # freed after the factorisation, not needed since
    assert stats.retries == 1  # the jump: the old factor failed, a new P was made
    assert system.ksp.getInitialGuessNonzero()
    factor = system.ksp.getPC().getFactorMatrix()
    assert factor.getMumpsIcntl(24) == 1
    assert system.relative_residual() < 1e-10
    problem.destroy()
    direct.destroy()


def test_reuse_needs_a_factorisation():
    """With a preconditioner that is no factorisation, "reuse" sets it up every solve
    (as "direct"); a bad strategy name is an InputError."""
    problem, points, cells = cylinder_problem(
        "reuse",
        petsc_options={"ksp_type": "cg", "pc_type": "jacobi", "ksp_rtol": 1e-12},
    )
    assert not problem.system.reusing
    assert problem.system.P is problem.system.A
    got = solve_for(problem, smooth_mu(points, cells))
    direct, _, _ = cylinder_problem("direct")
    assert relative(got, solve_for(direct, smooth_mu(points, cells))) < 1e-8
    assert problem.timings.solver.factorisations == 0
    problem.destroy()
    direct.destroy()
    with pytest.raises(qcfem.InputError, match="solver must be one of direct, reuse"):
        cylinder_problem("lu")
    with pytest.raises(qcfem.InputError, match="rtol"):
        ReusePolicy(rtol=0.0)


def test_singular_system_is_reported_under_reuse():
    """Only x prescribed: the null pivots of the first factorisation are a SolverError."""
    points, cells = shapes.rectangle(6, 6)
    surface = qcfem.create_surface_mesh(points, cells)
    fixed = np.zeros(points.shape, dtype=bool)
    fixed[surface.boundary_vertices, 0] = True
    with pytest.raises(qcfem.SolverError, match="singular"):
        qcfem.lsqc_map(surface, fixed=fixed, solver=SolverOptions(method="reuse"))


def test_cli_solver_option(tmp_path):
    """--solver direct and the default give the same map; the JSON reports count what
    the solves did."""
    points, cells, target = examples.cylinder(16, 6)
    qcfem.write_surface(tmp_path / "s.off", points, cells)
    qcfem.write_surface(tmp_path / "t.off", target, cells)
    common = ["map", str(tmp_path / "s.off"), "--target", str(tmp_path / "t.off"), "--quiet"]
    common += ["--max-iter", "10", "--tol", "0"]
    assert main([*common, "-o", str(tmp_path / "a.off"), "--report", str(tmp_path / "a.json")]) == 0
    direct = ["--solver", "direct", "--report", str(tmp_path / "b.json")]
    assert main([*common, "-o", str(tmp_path / "b.off"), *direct]) == 0
    reuse = json.loads((tmp_path / "a.json").read_text())["solver"]
    refactorise = json.loads((tmp_path / "b.json").read_text())["solver"]
    assert (reuse["strategy"], reuse["krylov"]) == ("reuse", "cg")
    assert (refactorise["strategy"], refactorise["krylov"]) == ("direct", None)
    assert refactorise["solves"] == refactorise["factorisations"] == reuse["solves"] >= 10
    assert 1 <= reuse["factorisations"] < reuse["solves"] // 2
    assert reuse["krylov_iterations"] >= reuse["solves"]
    assert refactorise["krylov_iterations"] == reuse["retries"] == 0
    a = qcfem.read_surface(tmp_path / "a.off")
    b = qcfem.read_surface(tmp_path / "b.off")
    assert relative(a.points, b.points) < 1e-8
    assert relative(a.points, points) > 1e-3  # the map moved the vertices


@pytest.mark.parametrize("constraint", CONSTRAINTS)
def test_identity_solves_the_system(constraint):
    """mu = 0 with unmoved prescribed vertices: the identity map (the Krylov reference)
    solves the system, so the tolerance relative to its residual would be 0; the
    round-off floor and the residual check accept the new factor's solution."""
    points, cells, _ = examples.cylinder(16, 6)
    fixed = np.isclose(points[:, 2], 0.0)
    result = qcfem.lsqc_map(
        points, cells, fixed=fixed, constraint=constraint, solver=SolverOptions(method="reuse")
    )
    assert np.abs(result.points - points).max() < 1e-10
    assert result.problem.timings.solver.factorisations == 1


def test_out_of_core_factor_gives_the_same_map(tmp_path, monkeypatch):
    """``--out-of-core`` (MUMPS ICNTL(22) = 1): the factor lives in files of
    $MUMPS_OOC_TMPDIR while the problem does, which are gone after ``destroy``; the
    maps of a reused factor equal those of the in-core one."""
    from qcfem.lsqc.linear import DEFAULT_PETSC_OPTIONS, OUT_OF_CORE_OPTIONS

    ooc = tmp_path / "ooc"
    ooc.mkdir()
    monkeypatch.setenv("MUMPS_OOC_TMPDIR", str(ooc))
    points, cells, target = examples.cylinder(32, 10)
    mu = smooth_mu(points, cells, 0.2)
    maps = []
    for options in (None, {**DEFAULT_PETSC_OPTIONS, **OUT_OF_CORE_OPTIONS}):
        problem = LSQCProblem(
            qcfem.create_surface_mesh(points, cells, MPI.COMM_SELF),
            boundary=PrescribedBoundary(target=target),
            constraint="normal",
            solver=SolverOptions(petsc_options=options),
        )
        maps.append([solve_for(problem, mu), solve_for(problem, 1.1 * mu)])
        assert bool(list(ooc.iterdir())) == (options is not None)
        problem.destroy()
    assert not list(ooc.iterdir())
    for got, expected in zip(maps[1], maps[0], strict=True):
        assert relative(got, expected) < 1e-10


def test_cli_krylov_rtol_needs_the_reuse_solver(tmp_path, capsys):
    """``--krylov-rtol`` with ``--solver direct`` (no Krylov method) or out of (0, 1)
    is a one-line error before anything is read."""
    missing = str(tmp_path / "absent.off")  # never read: the options fail first
    for extra, message in (
        (["--solver", "direct", "--krylov-rtol", "1e-8"], "goes with --solver reuse"),
        (["--krylov-rtol", "2"], "must be in (0, 1)"),
    ):
        assert main(["map", missing, "-o", str(tmp_path / "o.vtu"), *extra]) == 2
        assert message in capsys.readouterr().err
    assert main(["remesh", missing, "-o", str(tmp_path / "o.off"), "--krylov-rtol", "0"]) == 2
    assert "must be in (0, 1)" in capsys.readouterr().err
