"""Tests of the normal- and area-constrained LSQC solves (paper, Sections 4.1 and 4.2).

Normal: ``[[K, B^T], [B, -eps M]] [v, rho] = [-K x, 0]`` with a P1 multiplier;
area: ``[[K, c^T], [c, 0]] [v, lambda] = [-K x, 0]`` with one Real multiplier
and one pinned vertex on a closed surface.
"""

import numpy as np
import pytest
from doc_reference import cell_areas, constrained_lsqc, unit_normals

import qcfem
from qcfem.cli import main
from qcfem.examples import shapes
from qcfem.geometry.metrics import map_quality, surface_area
from qcfem.lsqc.boundary import PrescribedBoundary
from qcfem.lsqc.problem import LSQCProblem
from qcfem.options import DEFAULT_EPS, SolverOptions

CONSTRAINTS = ["normal", "area"]


# ----------------------------------------------------------------------------------------
# helpers


def bbox_diagonal(points: np.ndarray) -> float:
    """Length of the bounding box diagonal."""
    return float(np.linalg.norm(np.ptp(points, axis=0)))


def smooth_mu(points: np.ndarray, cells: np.ndarray, modulus: float = 0.2) -> np.ndarray:
    """A non-constant coefficient: ``modulus exp(2 i g(centroid))`` for a smooth g."""
    u = points[cells].mean(axis=1) / bbox_diagonal(points)
    return modulus * np.exp(4j * np.pi * (u[:, 0] + 2 * u[:, 1] - u[:, 2]))


def perturbed_torus() -> tuple[np.ndarray, np.ndarray]:
    """shapes.torus with every vertex moved randomly by up to a quarter of the spacing."""
    points, cells = shapes.torus(32, 16)
    h = 2 * np.pi * 0.4 / 16
    rng = np.random.default_rng(1)
    return points + 0.25 * h * rng.uniform(-1, 1, points.shape), cells


def read_shared(folder, name: str) -> tuple[np.ndarray, np.ndarray]:
    """Points and cells of a real mesh."""
    data = qcfem.read_surface(folder / name)
    return data.points, data.cells


def cylinder_fixed_circles() -> tuple[np.ndarray, np.ndarray]:
    """A round cylinder (both boundary circles are prescribed by default)."""
    return shapes.cylinder(24, 6)


# ----------------------------------------------------------------------------------------
# fixtures


@pytest.fixture(scope="module")
def double_torus(shared_meshes):
    """The closed genus-2 mesh double-torus-femus.off."""
    return read_shared(shared_meshes, "double-torus-femus.off")


@pytest.fixture(scope="module")
def gpp_torus(shared_meshes):
    """The closed irregular genus-1 mesh gpp-torus.off."""
    return read_shared(shared_meshes, "gpp-torus.off")


@pytest.fixture(scope="module")
def closed_surfaces():
    """Closed surfaces of genus 0 and 1 (always available)."""
    return {"icosphere": shapes.icosphere(3), "torus": shapes.torus()}


# ----------------------------------------------------------------------------------------
# the identity is the exact solution for mu = 0


@pytest.mark.parametrize("constraint", CONSTRAINTS)
@pytest.mark.parametrize("name", ["icosphere", "torus"])
def test_identity_on_closed_surfaces(closed_surfaces, name, constraint):
    """mu = 0, native structure: the identity solves both constrained problems (genus 0, 1)."""
    points, cells = closed_surfaces[name]
    result = qcfem.lsqc_map(points, cells, constraint=constraint)
    assert np.abs(result.points - points).max() < 1e-10 * bbox_diagonal(points)
    assert result.report["pinned_vertex"] == (constraint == "area")
    assert result.report["prescribed_coordinates"] == (3 if constraint == "area" else 0)


@pytest.mark.parametrize("constraint", CONSTRAINTS)
def test_identity_on_double_torus(double_torus, constraint):
    """mu = 0: the identity on the genus-2 double-torus-femus.off."""
    points, cells = double_torus
    result = qcfem.lsqc_map(points, cells, constraint=constraint)
    assert result.surface.summary["genus"] == 2
    assert np.abs(result.points - points).max() < 1e-10 * bbox_diagonal(points)


@pytest.mark.parametrize("constraint", CONSTRAINTS)
def test_identity_with_prescribed_boundary(constraint):
    """Both circles of a cylinder prescribed, mu = 0: each constraint gives the identity."""
    points, cells = cylinder_fixed_circles()
    result = qcfem.lsqc_map(points, cells, constraint=constraint)
    assert result.report["prescribed_coordinates"] == 3 * 2 * 24
    assert not result.report["pinned_vertex"]
    assert np.abs(result.points - points).max() < 1e-10 * bbox_diagonal(points)


@pytest.mark.parametrize("constraint", CONSTRAINTS)
def test_identity_with_sliding_boundary(constraint):
    """Cylinder, bottom circle fixed, top circle slides in its plane (z only): identity."""
    points, cells = cylinder_fixed_circles()
    surface = qcfem.create_surface_mesh(points, cells)
    boundary = surface.boundary_vertices
    fixed = np.zeros(points.shape, dtype=bool)
    fixed[boundary, 2] = True
    fixed[boundary & (points[:, 2] < 0.5)] = True
    result = qcfem.lsqc_map(surface, fixed=fixed, constraint=constraint)
    assert result.report["prescribed_coordinates"] == 4 * 24
    assert np.abs(result.points - points).max() < 1e-10 * bbox_diagonal(points)


@pytest.mark.parametrize("constraint", ["normal", "area"])
def test_slide_keeps_free_boundary_vertices_on_the_boundary(constraint):
    """A square with only its corners prescribed, mapped with a constant coefficient:
    with ``slide`` each free boundary vertex stays on the tangent line of its side to
    ``1 / SLIDE_PENALTY`` of its move along it (measured: 5e-5 and 4e-5; without, the
    sides bulge by 1.3 and 0.64 of the moves); mu = 0 gives the identity, so the
    penalty's right-hand side matches its matrix."""
    from qcfem.lsqc.problem import SLIDE_PENALTY

    points, cells = shapes.rectangle(16, 16, perturb=0.2, seed=3)
    surface = qcfem.create_surface_mesh(points, cells)
    boundary = surface.boundary_vertices
    corner = np.isin(points[:, 0], [0.0, 1.0]) & np.isin(points[:, 1], [0.0, 1.0])
    fixed = np.zeros(points.shape, dtype=bool)
    fixed[corner] = True
    across = {}
    for slide in (False, True):
        problem = LSQCProblem(
            surface, constraint=constraint, boundary=PrescribedBoundary(fixed), slide=slide
        )
        with problem:
            problem.set_mu(np.zeros(surface.num_owned_cells))
            problem.solve()
            assert np.abs(problem.image() - points).max() < 1e-10
            problem.set_mu(np.full(surface.num_owned_cells, 0.3 + 0.2j))
            problem.solve()
            image = problem.image()
        move = image - points
        vertical = boundary & ~corner & np.isin(points[:, 0], [0.0, 1.0])
        horizontal = boundary & ~corner & np.isin(points[:, 1], [0.0, 1.0])
        off = np.concatenate([np.abs(move[vertical, 0]), np.abs(move[horizontal, 1])])
        along = np.concatenate([np.abs(move[vertical, 1]), np.abs(move[horizontal, 0])])
        across[slide] = off.max() / along.max()
    assert across[True] < 10 / SLIDE_PENALTY < 0.1 < across[False]


@pytest.mark.parametrize("constraint", CONSTRAINTS)
def test_identity_on_torus_with_boundary(shared_meshes, constraint):
    """torus-with-boundary.off with its boundary loop prescribed, mu = 0: identity."""
    points, cells = read_shared(shared_meshes, "torus-with-boundary.off")
    result = qcfem.lsqc_map(points, cells, constraint=constraint)
    assert result.report["prescribed_coordinates"] > 0
    assert np.abs(result.points - points).max() < 1e-10 * bbox_diagonal(points)


# ----------------------------------------------------------------------------------------
# non-constant mu
#
# The blocked systems themselves are checked against an independent NumPy/SciPy
# solve in test_constraints_reference.py; here the report figures of real meshes.


@pytest.fixture(scope="module", params=["gpp-torus", "perturbed-torus"])
def irregular_torus(request):
    """A closed irregular genus-1 mesh: gpp-torus.off (skipped when absent) or a perturbed one."""
    if request.param == "perturbed-torus":
        return request.param, perturbed_torus()
    return request.param, request.getfixturevalue("gpp_torus")


def test_normal_constraint_with_varying_mu(irregular_torus):
    """Normal constraint, non-constant mu: the report's figures are those of the
    independent solve (doc_reference) to 1e-8, and that map has no folds.

    The bounds are not taken from qcfem's output: the figures of two direct solves
    of the same system agree to rounding (measured: 1e-12 in the positions).
    """
    name, (points, cells) = irregular_torus
    mu = smooth_mu(points, cells)
    result = qcfem.lsqc_map(points, cells, mu=mu, constraint="normal")
    report = result.report
    eps = DEFAULT_EPS * surface_area(points, cells) / len(cells)
    fixed = np.zeros(len(points), dtype=bool)
    ref, _ = constrained_lsqc(points, cells, mu, "normal", fixed, points, eps=eps)
    expected = map_quality(points, ref, cells)
    print(f"\n{name} normal: {expected}")
    assert report["folds"] == expected["folds"] == 0
    for key in ("max_deviation", "min_angle_deg", "area_ratio"):
        assert report[key] == pytest.approx(expected[key], rel=1e-8), key
    v = ref - points
    normal = unit_normals(points, cells)
    # <v, N> of a P1 v on each cell, integrated exactly: mean over the cell of
    # <v, N>^2 = (sum_a t_a^2 + (sum_a t_a)^2) / 12 for vertex values t_a
    t = np.einsum("mak,mk->ma", v[cells], normal)
    vn2 = ((t**2).sum(1) + t.sum(1) ** 2) / 12
    vv = np.einsum("mak,mbk->mab", v[cells], v[cells])
    v2 = (np.einsum("maa->m", vv) + vv.sum(axis=(1, 2))) / 12
    areas = cell_areas(points, cells)
    residual = np.sqrt((vn2 * areas).sum() / (v2 * areas).sum())
    assert report["normal_residual"] == pytest.approx(residual, rel=1e-8)
    # the map moved: the coefficient was not ignored
    assert report["mu_abs_mean"] > 0.05
    assert np.abs(result.points - points).max() > 1e-2 * bbox_diagonal(points)


@pytest.mark.parametrize("name", ["icosphere", "gpp-torus"])
def test_area_constraint_is_second_order(request, closed_surfaces, name):
    """Area constraint: the area error is second order in the displacement.

    The constraint is the first variation of area, ``int div_S v = 0``, so the
    area of the image differs from the source's by ``O(|grad v|^2)``.  With
    ``mu`` halved (the displacement roughly halves) the area error must fall by
    4 (observed order in [1.8, 2.2]); a wrong or missing constraint gives order 1
    (and the solve would collapse to the pinned vertex without a constraint).
    """
    if name == "gpp-torus":
        points, cells = request.getfixturevalue("gpp_torus")
    else:
        points, cells = closed_surfaces[name]
    mu = smooth_mu(points, cells, modulus=1.0)
    errors = []
    for modulus in (0.1, 0.05):
        result = qcfem.lsqc_map(points, cells, mu=modulus * mu, constraint="area")
        assert result.report["folds"] == 0
        assert np.abs(result.points - points).max() > 1e-3 * bbox_diagonal(points)
        errors.append(abs(result.report["area_ratio"] - 1))
    order = np.log2(errors[0] / errors[1])
    print(f"\n{name} area: errors {errors}, order {order:.3f}")
    assert 1.8 < order < 2.2


# ----------------------------------------------------------------------------------------
# the blocked systems


def dense_matrix(problem: LSQCProblem) -> np.ndarray:
    """The assembled (serial) system matrix as a dense array."""
    problem.system.assemble()
    indptr, indices, values = problem.system.P.getValuesCSR()  # the monolithic matrix
    n = problem.system.P.getSize()[0]
    dense = np.zeros((n, n))
    for i in range(n):
        dense[i, indices[indptr[i] : indptr[i + 1]]] = values[indptr[i] : indptr[i + 1]]
    return dense


def test_normal_system_is_nonsingular():
    """The stabilised normal-constraint matrix ``[[K, B^T], [B, -eps M]]`` is invertible.

    With ``K`` (free rows; prescribed rows are identity) and ``eps M`` positive
    definite the matrix is symmetric quasi-definite, whose eigenvalues are at
    least ``min(lambda_min(K), lambda_min(eps M))`` in modulus (the positive ones
    are at least ``lambda_min(K)``, the negative ones at most
    ``-lambda_min(eps M)``).  The paper's ``+eps M`` would not be quasi-definite.
    """
    points, cells = cylinder_fixed_circles()
    problem = LSQCProblem(qcfem.create_surface_mesh(points, cells), constraint="normal")
    A = dense_matrix(problem)
    nv = 3 * len(points)
    assert np.abs(A - A.T).max() < 1e-14 * np.abs(A).max()
    lam_K = np.linalg.eigvalsh(A[:nv, :nv])[0]
    lam_D = np.linalg.eigvalsh(-A[nv:, nv:])[0]
    assert lam_K > 0 and lam_D > 0
    singular_values = np.linalg.svd(A, compute_uv=False)
    assert singular_values[-1] >= (1 - 1e-10) * min(lam_K, lam_D)
    # the blocks are dimensionless: eps M / h2 has eigenvalues about eps / 4
    assert lam_D > 0.1 * problem.eps


# ----------------------------------------------------------------------------------------
# errors


def test_closed_surface_without_constraint_or_data(closed_surfaces):
    """A closed surface, no constraint, nothing prescribed: InputError asking for a constraint."""
    points, cells = closed_surfaces["torus"]
    with pytest.raises(qcfem.InputError, match=r"choose a constraint \(normal or area\)"):
        qcfem.lsqc_map(points, cells)
    surface = qcfem.create_surface_mesh(points, cells)
    with pytest.raises(qcfem.InputError, match="choose a constraint"):
        LSQCProblem(surface, boundary=PrescribedBoundary(fixed=np.zeros(points.shape, dtype=bool)))


@pytest.mark.parametrize("eps", [0.0, -1e-3, float("nan")])
def test_eps_must_be_positive(closed_surfaces, eps):
    """eps <= 0 (or NaN) with the normal constraint: InputError saying eps must be positive."""
    points, cells = closed_surfaces["torus"]
    with pytest.raises(qcfem.InputError, match="eps must be a positive number"):
        qcfem.lsqc_map(points, cells, constraint="normal", solver=SolverOptions(eps=eps))


def test_unknown_constraint(closed_surfaces):
    """An unknown constraint name is an InputError listing the valid ones."""
    points, cells = closed_surfaces["torus"]
    with pytest.raises(qcfem.InputError, match="none, normal, area"):
        qcfem.lsqc_map(points, cells, constraint="volume")


def test_cli_eps_must_be_positive(tmp_path, capsys):
    """qcfem map --eps 0 with the normal constraint: exit status 2, the eps advice."""
    points, cells = shapes.icosphere(1)
    qcfem.write_surface(tmp_path / "s.off", points, cells)
    args = ["map", str(tmp_path / "s.off"), "-o", str(tmp_path / "o.off"), "--quiet"]
    args += ["--constraint", "normal", "--method", "lsqc", "--eps", "0"]
    assert main(args) == 2
    assert "eps must be a positive number" in capsys.readouterr().err
    assert not (tmp_path / "o.off").exists()
