"""The length-scale phase smoothers of the QC Iteration (issue 24) and the new default.

* :class:`DiffusionPhaseSmoother` keeps a parallel phase field (constant in the
  plane);
* :class:`HarmonicPhaseSmoother` keeps a phase whose argument is harmonic (not
  parallel: ``exp(-3 i y)``) to round-off and damps a non-harmonic bump, which one
  Jacobi step of Algorithm 4 hardly moves;
* their PETSc objects are private (a user's global PETSc options do not reach
  them) and freed when the iteration ends;
* the default ``teichmuller_map`` on the C-shaped sector (folded LSCM start) at two
  levels reaches |mu| mean within 0.5% of the exact 0.6219 and |mu| max within 0.5%
  of the vertex interpolant's, fold-free, in at most 60 iterations;
* on the half annulus (an exact Teichmüller map) the iteration count does not grow
  over three levels.
"""

import numpy as np
import pytest
from petsc4py import PETSc

import qcfem
from qcfem.examples import annular_sector_map, shapes
from qcfem.iteration.phase import DiffusionPhaseSmoother, HarmonicPhaseSmoother, PhaseSmoother
from qcfem.iteration.qc import QCIteration
from qcfem.lsqc.beltrami import mu_from_input
from qcfem.lsqc.boundary import PrescribedBoundary
from qcfem.lsqc.problem import LSQCProblem
from qcfem.options import IterationOptions


def first_edge_angle(points, cells):
    e = points[cells[:, 1]] - points[cells[:, 0]]
    return np.arctan2(e[:, 1], e[:, 0])


@pytest.fixture(scope="module")
def grid():
    # a structured grid: the two-point fluxes through centroids are exact for linear
    # arguments there (on perturbed meshes they are not: ISSUE24_REPORT.md, open problem 2)
    points, cells = shapes.rectangle(24, 24)
    surface = qcfem.create_surface_mesh(points, cells)
    problem = LSQCProblem(surface)
    theta = problem.frames.edge_theta
    yield points, cells, surface, theta
    problem.destroy()


def local(surface, points, cells, global_mu):
    """A field given in the plane's frame, in every local cell's frame."""
    return mu_from_input(surface, global_mu * np.exp(-2j * first_edge_angle(points, cells)))


def phase_error(a, b):
    return np.abs(np.angle(a / b)).max()


def test_diffusion_keeps_parallel_field(grid):
    points, cells, surface, theta = grid
    mu = local(surface, points, cells, np.full(len(cells), 0.4 + 0.3j))
    with_diffusion = DiffusionPhaseSmoother(surface, theta, length=0.1)
    assert phase_error(with_diffusion.smooth_phase(mu), mu) < 1e-12
    with_diffusion.destroy()
    with_diffusion.destroy()  # idempotent
    assert with_diffusion.system.destroyed


def test_harmonic_keeps_harmonic_argument_and_damps_the_rest(grid):
    points, cells, surface, theta = grid
    centroid = points[cells].mean(axis=1)
    x, y = centroid[:, 0], centroid[:, 1]
    exact = local(surface, points, cells, 0.5 * np.exp(-3j * y))  # arg -3y: harmonic
    harmonic = HarmonicPhaseSmoother(surface, theta, length=0.1, local=0.0)
    assert phase_error(harmonic.smooth_phase(exact), exact) < 1e-8
    # the diffusion smoother is biased on it (it is not parallel)
    diffusion = DiffusionPhaseSmoother(surface, theta)
    assert phase_error(diffusion.smooth_phase(exact), exact) > 1e-2
    bump = np.exp(-40 * ((x - 0.5) ** 2 + (y - 0.5) ** 2))  # not harmonic
    noisy = local(surface, points, cells, 0.5 * np.exp(-3j * y + 0.5j * bump))
    out = harmonic.smooth_phase(noisy)
    assert phase_error(out, exact) < 0.5 * phase_error(noisy, exact)
    # one Jacobi step of Algorithm 4 hardly moves a bump of this size
    edge = PhaseSmoother(surface, theta).smooth_phase(noisy)
    assert phase_error(edge, exact) > 0.8 * phase_error(noisy, exact)
    harmonic.destroy()
    diffusion.destroy()


def test_private_petsc_objects_freed_and_untouched_by_global_options(grid):
    """A user's global ``-ksp_type``/``-pc_type`` do not reach the smoothers' solves (their
    own options prefix), and the iteration frees the smoothers' PETSc objects."""
    points, cells, surface, theta = grid
    y = points[cells].mean(axis=1)[:, 1]
    mu = local(surface, points, cells, 0.5 * np.exp(-3j * y + 0.3j * y**2))
    reference = HarmonicPhaseSmoother(surface, theta).smooth_phase(mu)
    options = PETSc.Options()
    options["ksp_type"], options["pc_type"] = "richardson", "none"
    try:
        harmonic = HarmonicPhaseSmoother(surface, theta)
        assert harmonic.system._ksp.getType() == "preonly"
        assert np.abs(harmonic.smooth_phase(mu) - reference).max() < 1e-13
        harmonic.destroy()
    finally:
        options.delValue("ksp_type")
        options.delValue("pc_type")
    image, _ = annular_sector_map(points)
    boundary = PrescribedBoundary(target=image)
    with LSQCProblem(surface, boundary=boundary) as problem:
        iteration = QCIteration(problem, IterationOptions(max_iter=3, tol=0))
        iteration.run()
        assert isinstance(iteration.smoother, DiffusionPhaseSmoother)  # the start folds
        assert iteration.smoother.system.destroyed  # freed when run() returned
        iteration.destroy()


def interpolant_max(points, cells, image):
    return np.abs(qcfem.beltrami_coefficient(points, cells, image=image)).max()


@pytest.mark.parametrize("n", [16, 32])
def test_default_reaches_sector_extremal_map(n):
    points, cells = shapes.rectangle(n, n)
    image, exact = annular_sector_map(points)
    report = qcfem.teichmuller_map(points, cells, target=image, max_iter=200).report
    assert report["stop_reason"] == "converged"
    assert report["iterations"] <= 60
    assert report["folds"] == 0
    assert abs(report["mu_abs_mean"] / exact - 1) < 5e-3
    assert report["mu_abs_max"] <= 1.005 * interpolant_max(points, cells, image)
    assert report["teichmuller_gap"] == pytest.approx(
        (report["mu_abs_max"] - report["mu_abs_mean"]) / report["mu_abs_mean"]
    )
    assert report["stopping"]["smoothing"] == "auto"
    stages = [h["stage"] for h in report["history"]]
    # the folded start needs the diffusion, and the run ends in the last stage (fine_length)
    assert stages[0] == 0 and stages[-1] == 2


def test_half_annulus_iterations_do_not_grow():
    counts = []
    for n in (16, 32, 64):
        points, cells = shapes.rectangle(n, n)
        image, exact = annular_sector_map(points, T=np.pi)
        report = qcfem.teichmuller_map(points, cells, target=image, max_iter=200).report
        assert report["stop_reason"] == "converged" and report["folds"] == 0
        assert abs(report["mu_abs_mean"] / exact - 1) < 5e-3
        counts.append(report["iterations"])
    assert max(counts) <= 40 and counts[-1] <= counts[0] + 3, counts


def test_edge_option_is_algorithm_4():
    points, cells = shapes.rectangle(16, 16)
    image, _ = annular_sector_map(points, T=np.pi)
    result = qcfem.teichmuller_map(points, cells, target=image, max_iter=5, tol=0, smoothing="edge")
    stopping = result.report["stopping"]
    assert (stopping["smoothing"], stopping["patience"], stopping["step"]) == ("edge", 0, "line")
    assert {h["stage"] for h in result.report["history"]} == {0}
    with pytest.raises(qcfem.InputError, match="smoothing must be one of auto, edge"):
        qcfem.teichmuller_map(points, cells, target=image, smoothing="nope")


def test_multiply_connected_default_not_worse_than_edge():
    """On the torus with boundary (fold-free start, not a topological disk) the length-scale
    stages stop on no progress (Remark 5.1) and ``"auto"`` ends with Algorithm 4 from where
    they started: |mu| max no worse than ``smoothing="edge"``'s (measured 0.2964 both, 61
    iterations; the stages before it 0.3006), in a bounded count, fold-free."""
    from qcfem.examples import data_mesh

    data = qcfem.read_surface(data_mesh("torus-with-boundary.off"))
    surface = qcfem.create_surface_mesh(data.points, data.cells)
    b = surface.boundary_vertices
    m = data.points[b].mean(axis=0)
    target = data.points.copy()
    target[b] = m + (data.points[b] - m) * [1.6, 1.0, 0.6] + [0.0, 1.0, 0.0]
    auto = qcfem.teichmuller_map(surface, target=target, max_iter=200).report
    edge = qcfem.teichmuller_map(
        surface, target=target, max_iter=200, smoothing="edge", patience=10
    ).report
    assert auto["folds"] == 0 and edge["folds"] == 0
    assert auto["stop_reason"] == "no_progress"
    assert auto["iterations"] < 100
    assert auto["mu_abs_max"] <= edge["mu_abs_max"] * (1 + 1e-9)
    assert any(h["stage"] == 3 for h in auto["history"])  # the edge stage ran
