"""Tests of the least-squares quasiconformal solve (paper, Algorithm 1) and Algorithm 3.

Exact solutions: affine maps of the plane, the harmonic map (mu = 0 with a
planar source), the axial stretch of a round cylinder and sliding boundary
conditions on a square.  Beltrami coefficients are relative to each cell's
first edge, so a coefficient moves between frames by ``exp(-2 i alpha)``.
"""

import numpy as np
import pytest
import scipy.sparse
import scipy.sparse.linalg

import qcfem
from qcfem.examples import shapes
from qcfem.lsqc.beltrami import mu_from_input
from qcfem.lsqc.boundary import PrescribedBoundary, boundary_loops
from qcfem.lsqc.problem import LSQCProblem
from qcfem.mesh.validate import validate_surface
from qcfem.options import SolverOptions

K = 0.3 + 0.2j  # f(z) = z + K conj(z), |K| < 1
NX = 10  # grid intervals of the perturbed square; mesh size 1 / NX


# ----------------------------------------------------------------------------------------
# helpers


def first_edge_angle(points: np.ndarray, cells: np.ndarray) -> np.ndarray:
    """Angle of each cell's first edge ``cell[0] -> cell[1]`` with the x axis (planar mesh)."""
    e = points[cells[:, 1]] - points[cells[:, 0]]
    return np.arctan2(e[:, 1], e[:, 0])


def affine_image(points: np.ndarray, k: complex = K) -> np.ndarray:
    """Positions of ``f(z) = z + k conj(z)`` applied to planar points (z = x + i y)."""
    z = points[:, 0] + 1j * points[:, 1]
    w = z + k * np.conj(z)
    return np.column_stack([w.real, w.imag, np.zeros(len(w))])


def random_rotation(seed: int) -> np.ndarray:
    """A random proper rotation of R^3."""
    q, r = np.linalg.qr(np.random.default_rng(seed).normal(size=(3, 3)))
    q = q * np.sign(np.diag(r))
    return q if np.linalg.det(q) > 0 else -q


def boundary_mask(points: np.ndarray, cells: np.ndarray) -> np.ndarray:
    """Vertices on a boundary edge (an edge used by one cell only)."""
    edges = np.sort(np.concatenate([cells[:, [0, 1]], cells[:, [1, 2]], cells[:, [2, 0]]]), 1)
    unique, count = np.unique(edges, axis=0, return_counts=True)
    mask = np.zeros(len(points), dtype=bool)
    mask[unique[count == 1].ravel()] = True
    return mask


def cotangent_laplacian(points: np.ndarray, cells: np.ndarray) -> scipy.sparse.csr_matrix:
    """P1 stiffness matrix (the cotangent Laplacian) of a triangle mesh in R^3."""
    p = points[cells]
    rows, cols, vals = [], [], []
    for i in range(3):
        j, k = (i + 1) % 3, (i + 2) % 3
        # cot of the angle at vertex i weights the opposite edge (j, k)
        a, b = p[:, j] - p[:, i], p[:, k] - p[:, i]
        cot = np.einsum("ij,ij->i", a, b) / np.linalg.norm(np.cross(a, b), axis=1)
        w = 0.5 * cot
        rows += [cells[:, j], cells[:, k], cells[:, j], cells[:, k]]
        cols += [cells[:, k], cells[:, j], cells[:, j], cells[:, k]]
        vals += [-w, -w, w, w]
    n = len(points)
    L = scipy.sparse.coo_matrix(
        (np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))), shape=(n, n)
    )
    return L.tocsr()


def doc_qc_distortion(
    points: np.ndarray, cells: np.ndarray, image: np.ndarray, mu: np.ndarray
) -> float:
    """``QC_mu`` by the component formula of discrete-formulation.md, in numpy.

    Reference triangle ``0, 1, w2`` with the cell's own angles; ``F_x, F_y``
    the derivatives of the P1 map along its axes; per cell
    ``(s^2 + |w|^2) / 2 * Im(w2) / 2``.
    """
    p, f = points[cells], image[cells]
    e1, e2 = p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]
    n = np.cross(e1, e2)
    N = n / np.linalg.norm(n, axis=1, keepdims=True)
    # w2 = (e2 along e1 + i e2 across e1) / |e1|: the cell scaled to a unit first edge
    l1 = np.linalg.norm(e1, axis=1)
    w2 = (np.einsum("ij,ij->i", e1, e2) + 1j * np.linalg.norm(n, axis=1)) / l1**2
    d1, d2 = f[:, 1] - f[:, 0], f[:, 2] - f[:, 0]
    Fx = d1
    Fy = (d2 - w2.real[:, None] * d1) / w2.imag[:, None]
    m1, m2 = mu.real[:, None], mu.imag[:, None]
    s = m2[:, 0] * np.einsum("ij,ij->i", N, Fx) - (1 + m1[:, 0]) * np.einsum("ij,ij->i", N, Fy)
    w = (1 - m1) * Fx - m2 * np.cross(N, Fx) + (1 + m1) * np.cross(N, Fy) - m2 * Fy
    return float(np.sum((s**2 + np.sum(w**2, axis=1)) / 2 * w2.imag / 2))


def cell_areas(points: np.ndarray, cells: np.ndarray) -> np.ndarray:
    """Areas of triangles."""
    p = points[cells]
    return 0.5 * np.linalg.norm(np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]), axis=1)


# ----------------------------------------------------------------------------------------
# fixtures


@pytest.fixture(scope="module")
def square():
    """A randomly perturbed triangulation of the unit square."""
    return shapes.rectangle(NX, NX, perturb=0.3, seed=3)


@pytest.fixture(scope="module")
def affine(square):
    """The affine map's image of the square and its Beltrami coefficient (Algorithm 3)."""
    points, cells = square
    image = affine_image(points)
    mu = qcfem.beltrami_coefficient(points, cells, image=image)
    return image, mu


# ----------------------------------------------------------------------------------------
# Beltrami coefficient of a map (Algorithm 3)


def test_beltrami_of_affine_map(square, affine):
    """Algorithm 3 gives ``k exp(-2 i phi)`` per cell for ``f(z) = z + k conj(z)``."""
    points, cells = square
    _, mu = affine
    expected = K * np.exp(-2j * first_edge_angle(points, cells))
    assert mu.shape == (len(cells),)
    assert np.abs(mu - expected).max() < 1e-13


@pytest.mark.parametrize("shift", [1, 2])
def test_beltrami_under_cyclic_rotation(square, affine, shift):
    """Rotating a cell's vertex list keeps ``|mu|``; the phase moves by ``exp(-2 i alpha)``."""
    points, cells = square
    image, mu = affine
    rolled = np.roll(cells, -shift, axis=1)
    mu_rolled = qcfem.beltrami_coefficient(points, rolled, image=image)
    alpha = first_edge_angle(points, rolled) - first_edge_angle(points, cells)
    assert np.abs(np.abs(mu_rolled) - np.abs(mu)).max() < 1e-13
    assert np.abs(mu_rolled - mu * np.exp(-2j * alpha)).max() < 1e-13
    # the phases really differ: the test would see a missing frame change
    assert np.abs(mu_rolled - mu).max() > 0.1


def test_beltrami_under_reversed_orientation(square, affine):
    """Reversing every cell keeps ``|mu|``; with normal -z the frame is conjugated.

    Seen from -z, ``z' = conj(z)`` and the map is ``z' + conj(k) conj(z')``;
    the first edge's angle about -z is ``-phi``: ``mu = conj(k exp(-2 i phi))``.
    """
    points, cells = square
    image, mu = affine
    reversed_cells = cells[:, ::-1].copy()
    mu_rev = qcfem.beltrami_coefficient(points, reversed_cells, image=image)
    phi = first_edge_angle(points, reversed_cells)
    assert np.abs(np.abs(mu_rev) - np.abs(mu)).max() < 1e-13
    assert np.abs(mu_rev - np.conj(K * np.exp(-2j * phi))).max() < 1e-13


# ----------------------------------------------------------------------------------------
# exact LSQC solutions


def test_affine_map_reproduced(square, affine):
    """With its own mu and boundary data, the LSQC solve reproduces the affine map."""
    points, cells = square
    image, mu = affine
    boundary = boundary_mask(points, cells)
    target = np.where(boundary[:, None], image, points)  # interior targets are ignored
    result = qcfem.lsqc_map(points, cells, mu=mu, target=target)
    assert np.abs(result.points - image).max() < 1e-12 / NX
    assert np.abs(result.mu - mu).max() < 1e-12
    # the interior moved: the solve did the work, not the initial positions
    assert np.abs(points - image)[~boundary].max() > 0.1


def test_affine_map_reproduced_rotated_in_3d(square, affine):
    """The same on a rotated and translated copy in R^3: mu is frame-free, so it is reused."""
    points, cells = square
    image, mu = affine
    R, t = random_rotation(7), np.array([0.4, -1.3, 2.2])
    source3, image3 = points @ R.T + t, image @ R.T + t
    assert np.abs(source3[:, 2] - source3[0, 2]).max() > 0.1  # not in a z = const plane
    mu3 = qcfem.beltrami_coefficient(source3, cells, image=image3)
    assert np.abs(mu3 - mu).max() < 1e-13
    result = qcfem.lsqc_map(source3, cells, mu=mu, target=image3)
    assert np.abs(result.points - image3).max() < 1e-12 / NX


def test_mu_zero_gives_harmonic_map(square):
    """mu = 0 on a planar source with full Dirichlet data is the P1 harmonic map.

    For a planar source ``2 |v-|^2 = |grad f|^2 / 2 - N.(f_x x f_y)`` and the
    second term integrates to a boundary quantity, so each coordinate is
    discrete harmonic: the cotangent Laplacian solved with scipy.
    """
    points, cells = square
    x, y = points[:, 0], points[:, 1]
    g = np.column_stack(
        [
            x + 0.3 * np.sin(np.pi * y),
            y + 0.4 * x**2 - 0.1 * x * y,
            0.5 * np.sin(2 * x) * np.cos(3 * y),
        ]
    )
    boundary = boundary_mask(points, cells)
    result = qcfem.lsqc_map(points, cells, target=g)

    L = cotangent_laplacian(points, cells)
    inner, outer = np.flatnonzero(~boundary), np.flatnonzero(boundary)
    expected = g.copy()
    L_ii = L[inner][:, inner].tocsc()
    for i in range(3):
        expected[inner, i] = scipy.sparse.linalg.spsolve(L_ii, -L[inner][:, outer] @ g[outer, i])
    assert np.abs(result.points - expected).max() < 1e-10
    # non-trivial: the harmonic extension is not the nonlinear map itself
    assert np.abs(expected - g)[inner].max() > 1e-3


def cylinder_stretch_mu(points: np.ndarray, cells: np.ndarray, a: float) -> np.ndarray:
    """Per-cell coefficient of ``(x, y, z) -> (x, y, a z)`` on a cylinder of axis z.

    Every cell contains a vertical edge, so the axis lies in its plane; with
    ``s`` the unit circumferential direction in the cell and ``t = N x s``, the
    map is ``(s, t) -> (s, a t)``, i.e. ``(1 + a)/2 w + (1 - a)/2 conj(w)``:
    ``mu = (1 - a)/(1 + a)`` relative to ``s`` (real, so the sign of ``s``
    does not matter), and ``exp(-2 i phi)`` times that relative to the first
    edge at angle ``phi`` from ``s`` counterclockwise about ``N``.
    """
    p = points[cells]
    n = np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0])
    N = n / np.linalg.norm(n, axis=1, keepdims=True)
    assert np.abs(N[:, 2]).max() < 1e-12  # the axis lies in every cell
    s = np.cross(N, [0.0, 0.0, 1.0])
    s /= np.linalg.norm(s, axis=1, keepdims=True)
    e = p[:, 1] - p[:, 0]
    phi = np.arctan2(np.einsum("ij,ij->i", N, np.cross(s, e)), np.einsum("ij,ij->i", s, e))
    return (1 - a) / (1 + a) * np.exp(-2j * phi)


def test_stretched_cylinder():
    """The analytic axial-stretch coefficient gives the stretched cylinder to round-off."""
    a = 1.6
    points, cells = shapes.cylinder(24, 6, radius=1.0, length=1.0)
    stretched = points * [1.0, 1.0, a]
    mu = cylinder_stretch_mu(points, cells, a)
    assert np.abs(qcfem.beltrami_coefficient(points, cells, image=stretched) - mu).max() < 1e-13

    result = qcfem.lsqc_map(points, cells, mu=mu, target=stretched)
    h = 1.0 / 6
    assert np.abs(result.points - stretched).max() < 1e-12 * h
    assert result.report["qc_distortion"] < 1e-25
    # the conformal (mu = 0) map with the same boundary is not the stretch
    lscm = qcfem.lsqc_map(points, cells, target=stretched)
    assert np.abs(lscm.points - stretched).max() > 1e-3


# ----------------------------------------------------------------------------------------
# QC distortion


def test_qc_distortion_of_affine_map(square, affine):
    """``QC`` vanishes for the map's own mu and is ``2 |k|^2 area`` for mu = 0.

    The doc's component formula, computed in numpy, gives the same value (so
    ``QC = int 2 |f_zbar - mu f_z|^2 dA`` without an extra constant factor).
    """
    points, cells = square
    image, mu = affine
    area = cell_areas(points, cells).sum()
    assert qcfem.qc_distortion(points, cells, image=image, mu=mu) < 1e-25
    qc0 = qcfem.qc_distortion(points, cells, image=image)
    doc0 = doc_qc_distortion(points, cells, image, np.zeros(len(cells), complex))
    assert doc0 == pytest.approx(2 * abs(K) ** 2 * area, rel=1e-12)
    assert qc0 == pytest.approx(2 * abs(K) ** 2 * area, rel=1e-12)


def test_qc_distortion_matches_doc_formula_in_3d():
    """On a curved surface with a random map and random mu, the UFL QC is the doc's formula."""
    points, cells = shapes.cylinder(12, 4)
    rng = np.random.default_rng(11)
    image = points + 0.1 * rng.normal(size=points.shape)
    mu = 0.5 * rng.uniform(size=len(cells)) * np.exp(2j * np.pi * rng.uniform(size=len(cells)))
    qc = qcfem.qc_distortion(points, cells, image=image, mu=mu)
    assert qc == pytest.approx(doc_qc_distortion(points, cells, image, mu), rel=1e-12)
    assert qc > 1e-3


# ----------------------------------------------------------------------------------------
# LSQCProblem reuse


def test_problem_reuse_matches_fresh_problems(square, affine):
    """One LSQCProblem solved for three mu equals three fresh problems; the KSP is kept.

    With the direct solver, to round-off (the default "reuse" solver agrees to
    its Krylov tolerance: tests/test_solver_reuse.py).
    """
    points, cells = square
    image, _ = affine
    surface = qcfem.create_surface_mesh(points, cells)
    problem = LSQCProblem(
        surface, boundary=PrescribedBoundary(target=image), solver=SolverOptions(method="direct")
    )
    ksp, matrix = problem.system.ksp, problem.system.A.handle
    rng = np.random.default_rng(5)
    m = len(cells)
    images = []
    for scale in (0.0, 0.3, 0.6):
        mu = scale * rng.uniform(size=m) * np.exp(2j * np.pi * rng.uniform(size=m))
        problem.set_mu(mu_from_input(surface, mu))
        problem.solve()
        reused = problem.image()
        fresh = qcfem.lsqc_map(points, cells, mu=mu, target=image).points
        assert np.abs(reused - fresh).max() < 1e-13
        images.append(reused)
        assert problem.system.ksp is ksp
        assert problem.system.ksp.getOperators()[0].handle == matrix
    # the three solves differ, so a stale matrix would be seen
    assert np.abs(images[1] - images[0]).max() > 1e-3
    assert np.abs(images[2] - images[1]).max() > 1e-3


# ----------------------------------------------------------------------------------------
# sliding boundary conditions


def test_sliding_boundary_gives_stretch(square):
    """x fixed on the sides, y on top and bottom, z everywhere: mu = 1/3 gives (2x, y).

    ``(2x, y) = 1.5 z + 0.5 conj(z)``: mu = 1/3 relative to the x axis.
    """
    points, cells = square
    x, y = points[:, 0], points[:, 1]
    stretch = points * [2.0, 1.0, 1.0]
    mu = np.exp(-2j * first_edge_angle(points, cells)) / 3
    assert np.abs(qcfem.beltrami_coefficient(points, cells, image=stretch) - mu).max() < 1e-13

    fixed = np.zeros(points.shape, dtype=bool)
    fixed[:, 0] = np.isclose(x, 0) | np.isclose(x, 1)
    fixed[:, 1] = np.isclose(y, 0) | np.isclose(y, 1)
    fixed[:, 2] = True
    result = qcfem.lsqc_map(points, cells, mu=mu, target=stretch, fixed=fixed)
    assert np.abs(result.points - stretch).max() < 1e-12
    # boundary vertices really slid: along the bottom, x was free
    bottom = np.isclose(y, 0) & ~fixed[:, 0]
    assert np.abs(result.points[bottom, 0] - x[bottom]).max() > 0.1


# ----------------------------------------------------------------------------------------
# errors


def test_closed_surface_needs_constraint():
    """A closed surface without prescribed coordinates or constraint is an InputError."""
    points, cells = shapes.icosphere(1)
    with pytest.raises(qcfem.InputError, match="constraint"):
        qcfem.lsqc_map(points, cells, constraint="none")


@pytest.mark.parametrize("method", ["lsqc", "teichmuller"])
@pytest.mark.parametrize("shape", ["point", "line"])
def test_a_collapsed_target_is_named(square, method, shape):
    """Every boundary vertex sent to one point (or the square's boundary onto a line):
    an InputError before any solve (before: a PETSc traceback, "Absolute tolerance nan",
    from the Teichmüller map, and NaN |mu| from the LSQC map)."""
    points, cells = square
    target = 3.0 * points + [1.0, 2.0, 0.0]
    target[:, 1] = 0.0 if shape == "line" else target[:, 1]
    if shape == "point":
        target[:] = [1.0, 2.0, 0.0]
    expected = "all coincide" if shape == "point" else "lie on one line"
    run = qcfem.lsqc_map if method == "lsqc" else qcfem.teichmuller_map
    with pytest.raises(qcfem.InputError, match=expected):
        run(points, cells, target=target)


def test_a_target_on_a_line_is_fine_for_points_on_one(square):
    """Prescribed vertices whose source positions lie on one line may keep doing so: the
    bottom edge fixed, stretched along itself, the rest free (a conformal map)."""
    points, cells = square
    fixed = np.isclose(points[:, 1], 0.0)
    target = points.copy()
    target[:, 0] *= 2.0
    result = qcfem.lsqc_map(points, cells, fixed=fixed, target=target)
    assert np.abs(result.mu).max() < 1e-8
    assert np.abs(result.points[fixed] - target[fixed]).max() < 1e-12


def _annulus() -> tuple[np.ndarray, np.ndarray]:
    """A 16 x 16 unit square grid without the cells near its centre: two boundary loops."""
    points, cells = shapes.rectangle(16, 16)
    cells = cells[np.linalg.norm(points[cells].mean(axis=1)[:, :2] - 0.5, axis=1) > 0.2]
    used, cells = np.unique(cells, return_inverse=True)
    return points[used], cells.reshape(-1, 3)


def _lemniscate(points: np.ndarray, cells: np.ndarray) -> np.ndarray:
    """The boundary loop sent, in its order, round a figure eight (turning number 0)."""
    (loop,) = boundary_loops(validate_surface(points, cells).boundary_edges)
    t = 2.0 * np.pi * np.arange(loop.size) / loop.size
    target = points.copy()
    target[loop, 0], target[loop, 1] = np.sin(t), np.sin(t) * np.cos(t)
    return target


@pytest.mark.parametrize("case", ["mirrored", "mirrored in 3d", "figure eight", "annulus"])
def test_a_target_every_map_folds_is_named(case):
    """A planar source's boundary sent to a mirrored loop, round a figure eight, or (with
    a hole) mirrored: the Teichmüller map is an InputError naming the loop before any
    solve (before: it ran to its end and reported 375 or 752 folds).  The valid targets
    of the same sources (a stretch) pass, with 0 folds; the LSQC map (one solve) of the
    bad ones is computed, folded."""
    rotation = np.linalg.qr(np.random.default_rng(1).normal(size=(3, 3)))[0]
    points, cells = _annulus() if case == "annulus" else shapes.rectangle(16, 16)
    mirror = points * [-1.0, 1.0, 1.0]
    target, expected = {
        "mirrored": (mirror, "turns -1 times .* the source's boundary \\+1: it is mirrored"),
        "mirrored in 3d": (mirror @ rotation.T, "turns -1 times"),
        "figure eight": (None, "turns \\+0 times .*figure eight"),
        "annulus": (mirror, "2 loops, from vertices 0, .* encloses an area of -0.875"),
    }[case]
    if case == "figure eight":
        target = _lemniscate(points, cells)
    source = points @ rotation.T if case == "mirrored in 3d" else points
    with pytest.raises(qcfem.InputError, match=expected):
        qcfem.teichmuller_map(source, cells, target=target)
    assert qcfem.lsqc_map(source, cells, target=target).report["folds"] > 0
    stretched = source * [1.5, 1.0, 1.0] if case != "mirrored in 3d" else 1.5 * source
    assert qcfem.teichmuller_map(source, cells, target=stretched).report["folds"] == 0


def test_mu_of_wrong_length(square):
    """mu with one value too few is an InputError naming the cell count."""
    points, cells = square
    with pytest.raises(qcfem.InputError, match=str(len(cells))):
        qcfem.lsqc_map(points, cells, mu=np.zeros(len(cells) - 1, complex))


IMAGE_FUNCTIONS = {"beltrami": qcfem.beltrami_coefficient, "qc": qcfem.qc_distortion}


@pytest.mark.parametrize("function", IMAGE_FUNCTIONS)
@pytest.mark.parametrize("rows, columns", [(-1, 3), (0, 2), (1, 3)])
def test_image_of_wrong_shape(square, function, rows, columns):
    """An image with a vertex too few or too many, or 2 columns: InputError with both shapes."""
    points, cells = square
    n = len(points)
    image = np.zeros((n + rows, columns))
    expected = rf"shape \({n}, 3\).*got \({n + rows}, {columns}\)"
    with pytest.raises(qcfem.InputError, match=expected):
        IMAGE_FUNCTIONS[function](points, cells, image=image)


@pytest.mark.parametrize("function", IMAGE_FUNCTIONS)
def test_image_not_finite(square, function):
    """NaN and infinite image positions: InputError naming the vertices."""
    points, cells = square
    image = points.copy()
    image[7, 1] = np.nan
    image[12, 0] = np.inf
    with pytest.raises(qcfem.InputError, match="vertices 7, 12 are not finite"):
        IMAGE_FUNCTIONS[function](points, cells, image=image)


def test_collapsed_image(square):
    """A cell collapsed to a point has no Beltrami coefficient: InputError naming it.

    Its neighbours, collapsed to segments, keep a finite coefficient (only cell 5
    is named), and QC stays finite.
    """
    points, cells = square
    image = points.copy()
    image[cells[5]] = points[cells[5]].mean(axis=0)
    with pytest.raises(qcfem.InputError, match=r"the image of cells 5 is degenerate"):
        qcfem.beltrami_coefficient(points, cells, image=image)
    assert np.isfinite(qcfem.qc_distortion(points, cells, image=image))
    # the whole map collapsed: every cell named (the first 10 and the count)
    message = rf"cells 0, 1, 2, 3, 4, 5, 6, 7, 8, 9 and {len(cells) - 10} more is degenerate"
    with pytest.raises(qcfem.InputError, match=message):
        qcfem.beltrami_coefficient(points, cells, image=np.zeros_like(points))


@pytest.mark.parametrize("shape", ["rows", "columns", "dtype"])
def test_fixed_of_wrong_shape(square, shape):
    """fixed with the wrong number of rows or columns, or not boolean, is an InputError."""
    points, cells = square
    n = len(points)
    fixed = {
        "rows": np.ones((n - 1, 3), dtype=bool),
        "columns": np.ones((n, 2), dtype=bool),
        "dtype": np.ones((n, 3), dtype=np.int64),
    }[shape]
    with pytest.raises(qcfem.InputError, match="fixed"):
        qcfem.lsqc_map(points, cells, fixed=fixed)


def test_singular_system_raises_solver_error(square):
    """Only x prescribed on the boundary: y and z are free up to translation (SolverError)."""
    points, cells = square
    surface = qcfem.create_surface_mesh(points, cells)
    fixed = np.zeros(points.shape, dtype=bool)
    fixed[surface.boundary_vertices, 0] = True
    with pytest.raises(qcfem.SolverError):
        qcfem.lsqc_map(surface, fixed=fixed)


def test_failed_factorisation_raises_solver_error(square):
    """Area constraint with every coordinate prescribed: the multiplier row is empty."""
    points, cells = square
    with pytest.raises(qcfem.SolverError):
        qcfem.lsqc_map(
            points,
            cells,
            fixed=np.ones(points.shape, dtype=bool),
            target=1.1 * points,
            constraint="area",
        )


def test_mixed_orientation_is_reoriented_and_mu_kept_in_listed_frames():
    """30% of the cells listed clockwise: the mesh is reoriented (and says so), mu of a
    listed-clockwise cell is the conjugate (its normal is -z), and LSQC still reproduces
    the affine map exactly."""
    points, cells = shapes.rectangle(10, 10, perturb=0.3, seed=1)
    flip = np.random.default_rng(0).random(cells.shape[0]) < 0.3
    mixed = cells.copy()
    mixed[flip] = mixed[flip][:, [0, 2, 1]]
    k = 0.3 + 0.2j
    z = points[:, 0] + 1j * points[:, 1]
    w = z + k * np.conj(z)
    image = np.stack([w.real, w.imag, points[:, 2]], axis=1)
    mu = qcfem.beltrami_coefficient(points, mixed, image=image)
    e = points[mixed[:, 1]] - points[mixed[:, 0]]
    expected = k * np.exp(-2j * np.arctan2(e[:, 1], e[:, 0]))
    expected[flip] = np.conj(expected[flip])
    assert np.abs(mu - expected).max() < 1e-13
    result = qcfem.lsqc_map(points, mixed, mu=mu, target=image)
    assert np.abs(result.points - image).max() < 1e-13
    assert result.report["folds"] == 0
    assert f"reoriented {int(flip.sum())} cells" in result.report["mesh"]["notes"][0]


def test_set_target_and_set_map_reuse_the_problem():
    """New boundary values without rebuilding equal a fresh problem; set_map evaluates
    QC and the displacement of a given map."""
    points, cells = shapes.rectangle(8, 8, perturb=0.2, seed=7)
    surface = qcfem.create_surface_mesh(points, cells)
    problem = qcfem.LSQCProblem(surface)
    problem.solve()
    assert np.abs(problem.image() - points).max() < 1e-14
    stretched = points * np.array([2.0, 1.0, 1.0])
    problem.set_target(stretched)
    problem.solve()
    fresh = qcfem.lsqc_map(points, cells, target=stretched)
    assert np.abs(problem.image() - fresh.points).max() < 1e-14
    problem.set_map(stretched)
    assert problem.qc_distortion() == pytest.approx(fresh.report["qc_distortion"], rel=1e-12)
    assert np.abs(problem.v.x.array.reshape(-1, 3)[:, 1:]).max() < 1e-14
