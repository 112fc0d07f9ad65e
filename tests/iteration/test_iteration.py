"""Tests of the QC Iteration (paper, Algorithm 2) and the phase smoothing (Algorithm 4).

Exact Teichmüller maps: the square to a 2x1 rectangle (|mu| = 1/3), the
axially stretched cylinder (|mu| = (a - 1)/(a + 1)) and the square to an
annular sector ``exp`` of an affine map (|mu| = |T - L|/(T + L)), whose
harmonic (mu = 0) map folds.
"""

import numpy as np
import pytest

import qcfem
from qcfem import examples
from qcfem.errors import InputError
from qcfem.examples import shapes
from qcfem.geometry import metrics
from qcfem.iteration.phase import PhaseSmoother
from qcfem.iteration.qc import QCIteration
from qcfem.lsqc.beltrami import as_complex, as_pairs, cell_values, mu_from_input, mu_to_input
from qcfem.lsqc.boundary import PrescribedBoundary
from qcfem.lsqc.problem import LSQCProblem
from qcfem.options import MU_BOUND, IterationOptions

K = 0.3 + 0.2j


# ----------------------------------------------------------------------------------------
# helpers


def first_edge_angle(points: np.ndarray, cells: np.ndarray) -> np.ndarray:
    """Angle of each cell's first edge with the x axis (planar mesh)."""
    e = points[cells[:, 1]] - points[cells[:, 0]]
    return np.arctan2(e[:, 1], e[:, 0])


def smoother_for(points: np.ndarray, cells: np.ndarray):
    """The surface and the PhaseSmoother built from an LSQCProblem's frames."""
    surface = qcfem.create_surface_mesh(points, cells)
    problem = LSQCProblem(surface)
    return surface, PhaseSmoother(surface, problem.frames.edge_theta)


def smooth_input(surface, smoother, mu: np.ndarray) -> np.ndarray:
    """Algorithm 4 on an input-ordered field, back in input order."""
    return mu_to_input(surface, smoother(mu_from_input(surface, mu)))


def reference_smoothing(points: np.ndarray, cells: np.ndarray, mu: np.ndarray) -> np.ndarray:
    """One Jacobi step of Algorithm 4 on a planar +z mesh, written from the doc in numpy.

    Each edge takes the mean over its cells of ``exp(-2 i theta) p_T`` (theta
    the edge's angle from the cell's first edge), each cell the mean over its
    edges of ``exp(2 i theta) p_e``; the norm is the mean ``|mu|``.
    """
    phase = mu / np.abs(mu)
    phi0 = first_edge_angle(points, cells)
    pairs = np.stack([cells[:, [0, 1]], cells[:, [1, 2]], cells[:, [2, 0]]], axis=1)
    d = points[pairs[..., 1]] - points[pairs[..., 0]]
    theta = np.arctan2(d[..., 1], d[..., 0]) - phi0[:, None]
    _, edge = np.unique(np.sort(pairs, axis=2).reshape(-1, 2), axis=0, return_inverse=True)
    edge = edge.reshape(-1, 3)
    moved = np.exp(-2j * theta) * phase[:, None]
    total = np.zeros(edge.max() + 1, complex)
    np.add.at(total, edge, moved)
    mean = total / np.bincount(edge.ravel())
    back = (np.exp(2j * theta) * mean[edge]).mean(axis=1)
    return np.abs(mu).mean() * np.exp(1j * np.angle(back))


def annular_sector(points: np.ndarray, T: float = 1.5 * np.pi):
    """The square onto a C-shaped annular sector (:func:`qcfem.examples.annular_sector_map`)."""
    return examples.annular_sector_map(points, T=T)


def stretch_fixed(points: np.ndarray, sliding: bool) -> np.ndarray | None:
    """Prescribed coordinates of the unit square: all on the boundary, or sliding sides."""
    if not sliding:
        return None
    x, y = points[:, 0], points[:, 1]
    fixed = np.zeros(points.shape, dtype=bool)
    fixed[:, 0] = np.isclose(x, 0) | np.isclose(x, 1)
    fixed[:, 1] = np.isclose(y, 0) | np.isclose(y, 1)
    fixed[:, 2] = True
    return fixed


# ----------------------------------------------------------------------------------------
# fixtures


@pytest.fixture(scope="module")
def square():
    """A randomly perturbed triangulation of the unit square."""
    return shapes.rectangle(12, 12, perturb=0.3, seed=4)


@pytest.fixture(scope="module")
def sector():
    """The square, its annular-sector image and the exact |mu| of that map."""
    points, cells = shapes.rectangle(16, 16)
    image, k = annular_sector(points)
    return points, cells, image, k


@pytest.fixture(scope="module")
def sector_maps(sector):
    """The LSCM (mu = 0) and the Teichmüller map with the sector's boundary values."""
    points, cells, image, _ = sector
    lscm = qcfem.lsqc_map(points, cells, target=image)
    teich = qcfem.teichmuller_map(points, cells, target=image, max_iter=200)
    return lscm, teich


# ----------------------------------------------------------------------------------------
# phase smoothing (Algorithm 4)


def test_smoothing_keeps_constant_field(square):
    """``mu_T = k exp(-2 i phi_T)`` is constant on a planar mesh: smoothing keeps it."""
    points, cells = square
    surface, smoother = smoother_for(points, cells)
    mu = K * np.exp(-2j * first_edge_angle(points, cells))
    local = mu_from_input(surface, mu)
    phase = smoother.smooth_phase(local)
    assert np.abs(phase - local / np.abs(local)).max() < 1e-13
    assert np.abs(smooth_input(surface, smoother, mu) - mu).max() < 1e-13


def test_smoothing_matches_reference(square):
    """PhaseSmoother on a random field equals the doc's Jacobi step written in numpy."""
    points, cells = square
    surface, smoother = smoother_for(points, cells)
    rng = np.random.default_rng(2)
    mu = rng.uniform(0.1, 0.6, len(cells)) * np.exp(2j * np.pi * rng.uniform(size=len(cells)))
    smoothed = smooth_input(surface, smoother, mu)
    assert np.abs(smoothed - reference_smoothing(points, cells, mu)).max() < 1e-13
    assert np.abs(np.abs(smoothed) - np.abs(mu).mean()).max() < 1e-13
    assert np.abs(smoothed - mu).max() > 0.1  # smoothing did change the field


@pytest.mark.parametrize("shift", [1, 2])
def test_smoothing_independent_of_vertex_order(square, shift):
    """Rotating every cell's vertex list and moving mu by ``exp(-2 i alpha)`` commutes with S."""
    points, cells = square
    rng = np.random.default_rng(3)
    mu = rng.uniform(0.1, 0.6, len(cells)) * np.exp(2j * np.pi * rng.uniform(size=len(cells)))
    surface, smoother = smoother_for(points, cells)
    smoothed = smooth_input(surface, smoother, mu)

    rolled = np.roll(cells, -shift, axis=1)
    alpha = first_edge_angle(points, rolled) - first_edge_angle(points, cells)
    surface_r, smoother_r = smoother_for(points, rolled)
    smoothed_r = smooth_input(surface_r, smoother_r, mu * np.exp(-2j * alpha))
    assert np.abs(smoothed_r * np.exp(2j * alpha) - smoothed).max() < 1e-13
    assert np.abs(smoothed_r - smoothed).max() > 0.1  # the frames really differ


# ----------------------------------------------------------------------------------------
# exact Teichmüller maps


@pytest.mark.parametrize("sliding", [False, True], ids=["dirichlet", "sliding"])
def test_square_to_rectangle(square, sliding):
    """Square to 2x1 rectangle: |mu| -> 1/3 on every cell and the map is the stretch."""
    points, cells = square
    stretch = points * [2.0, 1.0, 1.0]
    result = qcfem.teichmuller_map(
        points, cells, target=stretch, fixed=stretch_fixed(points, sliding)
    )
    modulus = np.abs(result.mu)
    assert modulus.std() < 1e-6
    assert abs(modulus.mean() - 1 / 3) < 1e-6
    assert np.abs(result.points - stretch).max() < 1e-8
    assert result.report["stop_reason"] == "exact"
    if sliding:  # the LSCM start is not the stretch: the iteration did the work
        assert result.report["history"][0]["qc"] > 1e-2


def test_stretched_cylinder():
    """Cylinder with one circle lifted by a = 1.8: |mu| -> (a - 1)/(a + 1) everywhere."""
    a = 1.8
    points, cells = shapes.cylinder(32, 8)
    stretched = points * [1.0, 1.0, a]
    result = qcfem.teichmuller_map(points, cells, target=stretched, tol=1e-16, max_iter=100)
    modulus = np.abs(result.mu)
    assert np.abs(modulus - (a - 1) / (a + 1)).max() < 1e-6
    assert np.abs(result.points - stretched).max() < 1e-6
    assert result.report["history"][0]["qc"] > 1e-2  # the LSCM start was far


def test_sector_lscm_folds(sector, sector_maps):
    """The harmonic (mu = 0) map onto the C-shaped sector folds; the exact map does not."""
    points, cells, image, _ = sector
    lscm, _ = sector_maps
    print(f"\nsector: LSCM folds {lscm.report['folds']} of {len(cells)}")
    assert lscm.report["folds"] > 0.1 * len(cells)
    assert qcfem.geometry.metrics.folds(points, image, cells).size == 0


def test_beltrami_and_folds_in_one_pass(sector, sector_maps):
    """The iteration's one evaluation of mu and orientation equals the two separate ones.

    On the folded LSCM map of the sector: the coefficient equals the interpolated
    one, and the folded cells are those the fold counter finds on its own and
    those of the positions (``metrics.folds``), in input numbering.
    """
    from qcfem.lsqc.beltrami import BeltramiEvaluator
    from qcfem.lsqc.folds import FoldCounter

    points, cells, _, _ = sector
    lscm, _ = sector_maps
    p = lscm.problem
    both = BeltramiEvaluator(p.f, p.kinv, p.W, orientation=True)
    alone = BeltramiEvaluator(p.f, p.kinv, p.W)
    mu_both, mu_alone = cell_values(both.compute()), cell_values(alone.compute())
    assert both.orientation is not None and alone.orientation is None
    assert np.abs(mu_both - mu_alone).max() <= 1e-14 * np.abs(mu_alone).max()
    counter = FoldCounter(p.surface, p.f, p.kinv)
    folded = counter.folded(both.orientation)
    assert np.array_equal(folded, counter.folded())
    expected = qcfem.geometry.metrics.folds(points, lscm.points, cells)
    assert folded.size == expected.size > 0
    assert np.array_equal(np.sort(p.surface.cell_input_index[folded]), np.sort(expected))
    assert counter.count(both.orientation) == lscm.report["folds"]


def test_sector_teichmuller_unfolds(sector, sector_maps):
    """The QC Iteration removes the folds and reaches nearly uniform |mu| = |T - L|/(T + L).

    Bounds from the discretisation error, not from this run: the half-annulus
    convergence study (test_half_annulus_converges_to_exact_mu) has errors of
    0.42% (mean) and 3.8% (max) at 16 cells a side; this sector is more
    distorted, so 1% and 5% here.  The map is compared with the LSCM's error.
    """
    points, cells, image, k = sector
    lscm, teich = sector_maps
    report = teich.report
    print(
        f"\nsector Teichmüller: folds {report['folds']} |mu| max {report['mu_abs_max']:.4f} "
        f"mean {report['mu_abs_mean']:.4f} (exact {k:.4f}) iterations {report['iterations']}"
    )
    assert report["folds"] == 0
    assert abs(report["mu_abs_mean"] / k - 1) < 0.01
    assert abs(report["mu_abs_max"] / k - 1) < 0.05
    # 100x closer to the exact map than the folded LSCM (measured 1.8 -> 0.012)
    assert np.abs(teich.points - image).max() < 0.01 * np.abs(lscm.points - image).max()


def test_line_search_never_increases_qc(sector):
    """Every line search lowers QC, and the next solve lowers it again (tol = 0, 40 steps)."""
    points, cells, image, _ = sector
    result = qcfem.teichmuller_map(points, cells, target=image, max_iter=40, tol=0.0)
    history = result.report["history"]
    assert len(history) == 40
    qc = np.array([h["qc"] for h in history])
    qc_ls = np.array([h["qc_line_search"] for h in history])
    # f_{k+1} minimises QC_{mu_{k+1}} among maps with the same data, f_k among them
    assert np.all(qc[1:] <= qc_ls[:-1] * (1 + 1e-10))
    assert qc[-1] < 0.05 * qc[0]  # the iteration made progress
    steps = [h["step"] for h in history[:-1]]
    assert all(t >= 0.0 for t in steps)
    assert history[-1]["step"] is None  # no update after the last solve


def test_torus_with_boundary(shared_meshes):
    """torus-with-boundary.off, boundary loop rotated 30 degrees about the axis: no folds."""
    data = qcfem.read_surface(shared_meshes / "torus-with-boundary.off")
    points, cells = data.points, data.cells
    surface = qcfem.create_surface_mesh(points, cells)
    c, s = np.cos(np.radians(30)), np.sin(np.radians(30))
    rotation = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    target = np.where(surface.boundary_vertices[:, None], points @ rotation.T, points)
    result = qcfem.teichmuller_map(surface, target=target, max_iter=100)
    report, history = result.report, result.report["history"]
    ratio = report["mu_abs_max"] / report["mu_abs_mean"]
    start = history[0]["mu_abs_max"] / history[0]["mu_abs_mean"]
    print(
        f"\ntorus-with-boundary: folds {report['folds']} |mu| max {report['mu_abs_max']:.4f} "
        f"mean {report['mu_abs_mean']:.4f} max/mean {ratio:.3f} (LSCM {start:.2f}) "
        f"iterations {report['iterations']} min angle {report['min_angle_deg']:.1f}"
    )
    assert report["folds"] == 0
    assert np.abs(result.points - target)[surface.boundary_vertices].max() < 1e-12
    assert history[-1]["qc"] < 0.2 * history[0]["qc"]
    assert ratio < 0.5 * start


# ----------------------------------------------------------------------------------------
# stopping and bookkeeping


def test_stopping_and_report(square):
    """tol = 0 runs exactly max_iter solves; history, callback and timings agree."""
    points, cells = square
    stretch = points * [2.0, 1.0, 1.0]
    records = []
    result = qcfem.teichmuller_map(
        points, cells, target=stretch, max_iter=5, tol=0.0, callback=records.append
    )
    report = result.report
    assert report["iterations"] == 5 == len(report["history"]) == len(result.history)
    assert report["stop_reason"] == "max_iter"
    assert [r.iteration for r in records] == list(range(5))
    assert [h["iteration"] for h in report["history"]] == list(range(5))
    assert set(report["history"][0]) >= {
        "iteration",
        "qc",
        "qc_line_search",
        "mu_abs_max",
        "mu_abs_mean",
        "folds",
        "displacement",
        "step",
        "backtracks",
        "seconds",
    }
    for h in report["history"]:  # every record carries its own phase times
        assert set(h["seconds"]) >= {"assemble", "solve", "beltrami", "smooth", "line_search"}
        assert h["folded_through"] is False and h["backtracks"] == 0
    timings = report["timings"]
    assert set(timings) == {"assemble", "solve", "beltrami", "smooth", "line_search", "total"}
    parts = sum(v for k, v in timings.items() if k != "total")
    assert timings["total"] == pytest.approx(parts)
    assert all(v > 0 for v in timings.values())

    # the returned map is the solve of the returned problem's coefficient
    problem = result.problem
    problem.solve()
    assert np.abs(problem.image() - result.points).max() < 1e-12

    # with tol > 0 the same problem stops early: the first update is exact
    exact = qcfem.teichmuller_map(points, cells, target=stretch, max_iter=5)
    assert exact.report["stop_reason"] == "exact"
    assert exact.report["iterations"] < 5
    assert exact.report["best_iteration"] == exact.report["iterations"] - 1


def test_line_search_value_matches_assembled_qc(sector):
    """The recorded QC after each line search (a closed form in t) equals QC_{mu_{k+1}}(f_k)
    assembled from the forms: checked in the callback, where mu is updated and f is not."""
    points, cells, image, _ = sector
    problem = qcfem.LSQCProblem(
        qcfem.create_surface_mesh(points, cells), boundary=PrescribedBoundary(target=image)
    )
    checked = []

    def check(record):
        if record.step is not None:
            assembled = problem.qc_distortion()
            checked.append(abs(assembled - record.qc_line_search) / max(record.qc, 1e-300))

    qcfem.QCIteration(problem, IterationOptions(max_iter=15, tol=0.0), callback=check).run()
    assert len(checked) == 14
    assert max(checked) < 1e-12


# ----------------------------------------------------------------------------------------
# an iteration users can trust: |mu| < 1, no avoidable folds, stops when done


def test_step_cap_keeps_mu_below_one():
    """From a folded start Algorithm 4 gives |mu_smooth| = 1.695 on every cell: the step
    is capped so that max |mu_k + t d| is exactly the bound, from zero and non-zero mu_k."""
    points, cells, image = examples.sector(12)
    problem = LSQCProblem(
        qcfem.create_surface_mesh(points, cells), boundary=PrescribedBoundary(target=image)
    )
    iteration = QCIteration(problem)
    n = len(cells)
    rng = np.random.default_rng(0)
    smooth = 1.695 * np.exp(2j * np.pi * rng.uniform(size=n))
    for mu_k in (np.zeros(n, complex), 0.9 * rng.uniform(size=n) * np.exp(1j * rng.normal(size=n))):
        direction = as_pairs(smooth - mu_k)
        step = iteration._step(1.0, 1.0, as_pairs(mu_k), direction)  # t0 = 1
        assert 0 < step < 1
        assert np.abs(mu_k + step * (smooth - mu_k)).max() == pytest.approx(MU_BOUND, abs=1e-12)
    # a step that stays inside is not touched
    assert iteration._step(0.1, 1.0, as_pairs(np.zeros(n)), as_pairs(smooth)) == 0.1
    problem.destroy()


def test_folded_start_every_iterate_below_one():
    """The fold demo's target: the LSCM folds (|mu| up to 30), every iterate mu_k has
    |mu| <= 1 - 1e-3 on every cell, and the iteration unfolds the map."""
    points, cells, image = examples.sector(24)
    problem = LSQCProblem(
        qcfem.create_surface_mesh(points, cells), boundary=PrescribedBoundary(target=image)
    )
    largest = []

    def check(record):
        largest.append(np.abs(as_complex(cell_values(problem.mu))).max())

    result = QCIteration(problem, IterationOptions(max_iter=60), callback=check).run()
    assert result.history[0].folds > 0.1 * len(cells)
    assert result.history[0].mu_abs_max > 10
    assert max(largest) <= MU_BOUND * (1 + 1e-12)
    assert result.history[result.best].folds == 0
    problem.destroy()


def test_returned_map_fold_free_where_plain_ends_folded():
    """Annular sector at 4608 cells: the iteration unfolds by iteration 13, folds again
    from iteration 19 (backtracking cannot prevent it) and is still folded at 60, the
    iterate plain Algorithm 2 returns.  The result is the best fold-free iterate."""
    points, cells, image = examples.sector(48)
    result = qcfem.teichmuller_map(
        points, cells, target=image, max_iter=60, tol=0.0, smoothing="edge"
    )
    history, report = result.report["history"], result.report
    assert history[-1]["folds"] > 0  # what plain Algorithm 2 would hand back
    assert any(h["backtracks"] > 0 for h in history)
    assert report["folds"] == 0
    assert metrics.folds(points, result.points, cells).size == 0  # independent count
    best = history[report["best_iteration"]]
    assert best["folds"] == 0
    assert report["mu_abs_max"] == pytest.approx(best["mu_abs_max"], rel=1e-10)
    assert report["mu_abs_max"] < 1


def test_fertility_equiangular_fold_free(shared_meshes):
    """fertility-femus.off, equi-angular structure, normal constraint: |mu| max drifts from
    0.69 towards 1 and the map folds; the result is fold-free with |mu| max < 0.75."""
    result = qcfem.teichmuller_map(
        shared_meshes / "fertility-femus.off",
        structure=qcfem.EquiangularStructure(),
        constraint="normal",
        max_iter=200,
        smoothing="edge",  # Algorithm 4 (the default does not drift there)
    )
    report = result.report
    print(
        f"\nfertility: best {report['best_iteration']} of {report['iterations']}, "
        f"|mu| max {report['mu_abs_max']:.3f} reason {report['stop_reason']}"
    )
    assert max(h["mu_abs_max"] for h in report["history"]) > 0.99
    assert report["folds"] == 0
    assert report["mu_abs_max"] < 0.75


def test_quick_start_stops_when_done():
    """The README cylinder stops by itself in fewer than 60 iterations, |mu| mean and max
    within 0.5% of a 1000-iteration run (measured 19 iterations, 1.7e-4 and 4.9e-5; with
    smoothing="edge", Algorithm 4: 58 iterations, 4e-4 and 5e-4)."""
    points, cells, target = examples.cylinder()
    stopped = qcfem.teichmuller_map(points, cells, target=target, max_iter=1000).report
    reference = qcfem.teichmuller_map(points, cells, target=target, max_iter=1000, tol=0.0).report
    assert stopped["stop_reason"] == "converged"
    assert stopped["iterations"] < 60
    assert reference["iterations"] == 1000
    for key in ("mu_abs_mean", "mu_abs_max"):
        assert abs(stopped[key] / reference[key] - 1) < 5e-3
    assert stopped["stopping"] == {
        "tol": 5e-3,
        "window": 5,
        "rate_max": 0.95,
        "best_band": 0.05,
        "mu_bound": MU_BOUND,
        "max_backtracks": 3,
        "clip": False,
        "anderson": 0,
        "smoothing": "auto",
        "patience": 20,
        "step": "full",
    }


def test_half_annulus_converges_to_exact_mu():
    """Square onto the half annulus exp(L y + i pi (1/2 - x)) (LSCM folds): the stopped
    |mu| approaches the exact 0.4818 under refinement.  Convergence study (default stop
    rule): mean error 0.42%, 0.12%, 0.10% and max error 3.8%, 2.1%, 1.2% at 16, 32, 64
    cells a side; the bounds are those errors at 16 and 32 with 20% room."""
    errors = []
    for n in (16, 32):
        points, cells = shapes.rectangle(n, n)
        image, k = annular_sector(points, T=np.pi)
        report = qcfem.teichmuller_map(points, cells, target=image, max_iter=1000).report
        assert report["stop_reason"] == "converged"
        assert report["folds"] == 0 < report["history"][0]["folds"]
        errors.append((report["mu_abs_mean"] / k - 1, report["mu_abs_max"] / k - 1))
    (mean16, max16), (mean32, max32) = errors
    assert 0 < mean16 < 0.005 and 0 < mean32 < 0.0015
    assert 0 < max32 < max16 < 0.046 and max32 < 0.025


def test_stop_rule_on_a_geometric_sequence():
    """mean |mu| = 0.3 (1 + 0.5 rho^k) with rho = 0.9: the rule stops at the first k whose
    estimated remaining change 0.5 rho^(k-W) / (1 + 0.5 rho^k) is below tol, and there the
    true remaining change is below tol too."""
    from qcfem.iteration.stopping import StopRule

    rule, rho, tol = StopRule(tol=1e-3, window=5), 0.9, 1e-3
    stop = None
    for k in range(400):
        mean = 0.3 * (1 + 0.5 * rho**k)
        if rule.update(qc=1.0, mu_mean=mean, mu_max=0.5, displacement=0.0):
            stop = k
            break
    expected = next(k for k in range(10, 400) if 0.5 * rho ** (k - 5) / (1 + 0.5 * rho**k) <= tol)
    assert stop == expected
    assert 0.5 * rho**stop / (1 + 0.5 * rho**stop) < tol
    never = StopRule(tol=0.0)
    assert not any(never.update(1.0, 0.3, 0.5, 0.0) for _ in range(50))
    with pytest.raises(ValueError):
        StopRule(tol=-1.0)


def test_best_iterate_order():
    """Fewest folds first; then |mu| max up to the band; then QC."""
    from qcfem.iteration.stopping import BestIterate

    best = BestIterate(band=0.05)
    assert best.offer(0, folds=10, mu_max=5.0, qc=9.0)
    assert best.offer(1, folds=0, mu_max=0.90, qc=5.0)  # fewer folds wins
    assert not best.offer(2, folds=1, mu_max=0.10, qc=0.1)  # more folds loses
    assert best.offer(3, folds=0, mu_max=0.70, qc=4.0)  # lower max
    assert best.offer(4, folds=0, mu_max=0.72, qc=3.0)  # within 5% of 0.70, lower QC
    assert not best.offer(5, folds=0, mu_max=0.80, qc=1.0)  # outside the band
    assert best.iteration == 4


def test_best_iterate_stale_when_folding():
    """No progress: ``patience`` iterates without a better one, or, after a fold-free
    best iterate, ``patience // 4`` folded ones in a row (a fold-free iterate between
    them starts the count again; a folded best never stops early)."""
    from qcfem.iteration.stopping import BestIterate

    best = BestIterate()
    for k, folds in enumerate([3, 0, 1, 2, 0, 1, 1, 1]):
        best.offer(k, folds=folds, mu_max=0.5 + 0.1 * k, qc=1.0)
        assert best.stale(k, patience=12) == (k == 7), k  # 3 folded after iterate 4
        assert best.stale(k, patience=8) == (k in (3, 6, 7)), k  # 2 in a row
        assert not best.stale(k, patience=16)  # waits for 4 in a row
        assert not best.stale(k, patience=0)  # never
    assert best.iteration == 1 and best.folded_since == 3
    folded = BestIterate()
    for k in range(12):
        folded.offer(k, folds=2, mu_max=0.9, qc=1.0 + k)  # never fold-free: plain patience
        assert folded.stale(k, patience=8) == (k >= 8)


def test_clip_and_start_checks():
    """clip=True keeps every step in [0, 1]; unclipped steps exceed 1 on the cylinder; a
    start with |mu| >= 1 is refused."""
    points, cells, target = examples.cylinder(24, 8)
    edge = {"smoothing": "edge"}  # the line search (the default takes full steps)
    clipped = qcfem.teichmuller_map(
        points, cells, target=target, clip=True, max_iter=20, tol=0, **edge
    )
    free = qcfem.teichmuller_map(points, cells, target=target, max_iter=20, tol=0, **edge)
    clipped_steps = [h["step"] for h in clipped.report["history"][:-1]]
    free_steps = [h["step"] for h in free.report["history"][:-1]]
    assert max(clipped_steps) == 1.0 and min(clipped_steps) >= 0
    assert max(free_steps) > 1.05
    problem = free.problem
    with pytest.raises(InputError, match="starting mu"):
        QCIteration(problem).run(np.full(problem.frames.angles.shape[0], 1.2 + 0j))
    with pytest.raises(InputError, match="max_iter"):
        QCIteration(problem, IterationOptions(max_iter=0))
    with pytest.raises(InputError, match="tol"):
        QCIteration(problem, IterationOptions(tol=-1))


def test_area_weighted_mean(square):
    """area_weighted: Algorithm 4's norm is the area-weighted mean |mu| (numpy check)."""
    points, cells = square
    surface = qcfem.create_surface_mesh(points, cells)
    problem = LSQCProblem(surface)
    iteration = QCIteration(problem, IterationOptions(area_weighted=True))
    rng = np.random.default_rng(5)
    p = points[cells]
    area = 0.5 * np.linalg.norm(np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]), axis=1)
    # |mu| grows with the cell area, so the weighted mean is larger than the plain one
    mu = 0.6 * area / area.max() * np.exp(2j * np.pi * rng.uniform(size=len(cells)))
    expected = (np.abs(mu) * area).sum() / area.sum()
    got = iteration.smoother.mean_norm(mu_from_input(surface, mu))
    assert got == pytest.approx(expected, rel=1e-13)
    assert abs(expected - np.abs(mu).mean()) > 1e-3  # the weights matter here


def test_set_mu_refuses_modulus_one(square):
    """LSQCProblem.set_mu refuses |mu| >= 1 or NaN from any caller, naming the input cells."""
    points, cells = square
    surface = qcfem.create_surface_mesh(points, cells)
    problem = LSQCProblem(surface)
    mu = np.full(len(cells), 0.5 + 0j)
    mu[[5, 17]] = [1.0, np.nan]
    with pytest.raises(InputError, match=r"cells 5, 17 .*\|mu\| >= 1"):
        problem.set_mu(mu_from_input(surface, mu))
    mu[[5, 17]] = 0.999
    problem.set_mu(mu_from_input(surface, mu))  # just inside is fine
    problem.destroy()


def test_stop_rule_is_invariant_under_similarity():
    """The default stop rule takes the same decisions on a scaled, rotated, moved copy:
    same iterations, reason and best iterate; |mu| equal to 1e-8, positions scaled."""
    points, cells, target = examples.cylinder(24, 8)
    rng = np.random.default_rng(7)
    rotation, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    shift = np.array([3.0, -1.0, 2.0])
    runs = {}
    for scale in (1e-3, 1.0, 1e3):
        source, image = (scale * x @ rotation.T + shift for x in (points, target))
        runs[scale] = qcfem.teichmuller_map(source, cells, target=image)
    ref = runs[1.0]
    for scale, run in runs.items():
        for key in ("iterations", "stop_reason", "best_iteration"):
            assert run.report[key] == ref.report[key], (scale, key)
        assert np.abs(np.abs(run.mu) - np.abs(ref.mu)).max() < 1e-8
        back = ((run.points - shift) @ rotation) / scale
        unit = (ref.points - shift) @ rotation
        assert np.abs(back - unit).max() < 1e-8 * np.abs(unit).max()
    assert ref.report["iterations"] > 10


def test_anderson_acceleration_same_map_in_far_fewer_iterations():
    """Half annulus (exact |mu| 0.4818) at 2048 cells: Anderson acceleration (depth 5) with
    full steps stops in a tenth of the iterations of the paper's iteration (measured 42
    against 436), at the same |mu| mean and max to 0.1%; QC still falls, no folds."""
    points, cells = shapes.rectangle(32, 32)
    image, _ = annular_sector(points, T=np.pi)
    edge = {"smoothing": "edge"}  # Algorithm 4 and its line search, where Anderson pays off
    plain = qcfem.teichmuller_map(points, cells, target=image, max_iter=1000, **edge).report
    fast = qcfem.teichmuller_map(
        points, cells, target=image, max_iter=1000, anderson=5, **edge
    ).report
    assert fast["stop_reason"] == plain["stop_reason"] == "converged"
    assert fast["iterations"] < 0.15 * plain["iterations"]
    assert fast["stopping"]["anderson"] == 5
    assert sum(h["accelerated"] for h in fast["history"]) > 0.5 * fast["iterations"]
    for key in ("mu_abs_mean", "mu_abs_max"):
        assert abs(fast[key] / plain[key] - 1) < 1e-3
    assert fast["folds"] == 0 and fast["history"][-1]["qc"] < 0.05 * fast["history"][0]["qc"]
    with pytest.raises(InputError, match="anderson"):
        qcfem.teichmuller_map(points, cells, target=image, anderson=-1)
