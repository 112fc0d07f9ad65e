"""Tests of the QC Iteration (paper, Algorithm 2) and the phase smoothing (Algorithm 4).

Exact Teichmüller maps: the square to a 2x1 rectangle (|mu| = 1/3), the
axially stretched cylinder (|mu| = (a - 1)/(a + 1)) and the square to an
annular sector ``exp`` of an affine map (|mu| = |T - L|/(T + L)), whose
harmonic (mu = 0) map folds.
"""

import numpy as np
import pytest

import qcfem
from qcfem import shapes
from qcfem.beltrami import mu_from_input, mu_to_input
from qcfem.problem import LSQCProblem
from qcfem.smoothing import PhaseSmoother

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


def annular_sector(points: np.ndarray, T: float = 1.5 * np.pi, L: float = np.log(3.0)):
    """``(x, y) -> exp(L y + i (T/2 - T x))``: the square onto a C-shaped annular sector.

    It is ``exp`` (conformal) after the affine ``(x, y) -> (L y, -T x)``, so
    ``|mu| = |T - L| / (T + L)`` everywhere: the Teichmüller map for its
    boundary values.
    """
    x, y = points[:, 0], points[:, 1]
    w = np.exp(L * y + 1j * (T / 2 - T * x))
    return np.column_stack([w.real, w.imag, np.zeros(len(w))]), abs(T - L) / (T + L)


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
    assert qcfem.metrics.folds(points, image, cells).size == 0


def test_sector_teichmuller_unfolds(sector, sector_maps):
    """The QC Iteration removes the folds and reaches nearly uniform |mu| = |T - L|/(T + L)."""
    points, cells, image, k = sector
    _, teich = sector_maps
    report = teich.report
    ratio = report["mu_abs_max"] / report["mu_abs_mean"]
    print(
        f"\nsector Teichmüller: folds {report['folds']} |mu| max {report['mu_abs_max']:.4f} "
        f"mean {report['mu_abs_mean']:.4f} (exact {k:.4f}) max/mean {ratio:.4f} "
        f"iterations {report['iterations']}"
    )
    assert report["folds"] == 0
    assert ratio < 1.035  # measured 1.022
    assert abs(report["mu_abs_mean"] - k) < 0.01  # measured 0.0027
    # close to the continuous Teichmüller map (diameter 6; measured 0.0145)
    assert np.abs(teich.points - image).max() < 0.05


def test_line_search_never_increases_qc(sector):
    """Every line search lowers QC, and the next solve lowers it again (tol = 0, 40 steps)."""
    points, cells, image, _ = sector
    result = qcfem.teichmuller_map(points, cells, target=image, max_iter=40, tol=0.0)
    history = result.report["history"]
    assert len(history) == 40
    qc = np.array([h["qc"] for h in history])
    qc_ls = np.array([h["qc_line_search"] for h in history])
    assert np.all(qc_ls <= qc * (1 + 1e-12) + 1e-28)
    # f_{k+1} minimises QC_{mu_{k+1}} among maps with the same data, f_k among them
    assert np.all(qc[1:] <= qc_ls[:-1] * (1 + 1e-10))
    assert qc[-1] < 0.05 * qc[0]  # the iteration made progress
    steps = [h["step"] for h in history[:-1]]
    assert all(0.0 <= t <= 1.0 for t in steps)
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
    problem = qcfem.LSQCProblem(qcfem.create_surface_mesh(points, cells), target=image)
    checked = []

    def check(record):
        if record.step is not None:
            assembled = problem.qc_distortion()
            checked.append(abs(assembled - record.qc_line_search) / max(record.qc, 1e-300))

    qcfem.QCIteration(problem, max_iter=15, tol=0.0, callback=check).run()
    assert len(checked) == 14
    assert max(checked) < 1e-12
