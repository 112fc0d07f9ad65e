"""Tests of the normal- and area-constrained LSQC solves (paper, Sections 4.1 and 4.2).

Normal: ``[[K, B^T], [B, -eps M]] [v, rho] = [-K x, 0]`` with a P1 multiplier;
area: ``[[K, c^T], [c, 0]] [v, lambda] = [-K x, 0]`` with one Real multiplier
and one pinned vertex on a closed surface.
"""

import dolfinx.fem
import numpy as np
import pytest
import ufl

import qcfem
from qcfem import shapes
from qcfem.beltrami import mu_from_input
from qcfem.forms import qc as qcforms
from qcfem.problem import LSQCProblem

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


@pytest.mark.parametrize("constraint", CONSTRAINTS)
def test_identity_on_torus_with_boundary(shared_meshes, constraint):
    """torus-with-boundary.off with its boundary loop prescribed, mu = 0: identity."""
    points, cells = read_shared(shared_meshes, "torus-with-boundary.off")
    result = qcfem.lsqc_map(points, cells, constraint=constraint)
    assert result.report["prescribed_coordinates"] > 0
    assert np.abs(result.points - points).max() < 1e-10 * bbox_diagonal(points)


# ----------------------------------------------------------------------------------------
# non-constant mu

# measured: gpp-torus max_deviation 2.0e-3, normal_residual 0.029;
# perturbed torus 4.4e-3, 0.11 (bounds about 3x above, max_deviation at most 1e-2)
NORMAL_BOUNDS = {"gpp-torus": (6e-3, 0.09), "perturbed-torus": (1e-2, 0.33)}


@pytest.fixture(scope="module", params=["gpp-torus", "perturbed-torus"])
def irregular_torus(request):
    """A closed irregular genus-1 mesh: gpp-torus.off (skipped when absent) or a perturbed one."""
    if request.param == "perturbed-torus":
        return request.param, perturbed_torus()
    return request.param, request.getfixturevalue("gpp_torus")


def test_normal_constraint_with_varying_mu(irregular_torus):
    """Normal constraint, non-constant mu: no folds, the image stays on the surface."""
    name, (points, cells) = irregular_torus
    result = qcfem.lsqc_map(points, cells, mu=smooth_mu(points, cells), constraint="normal")
    report = result.report
    print(
        f"\n{name} normal: folds {report['folds']} max_deviation {report['max_deviation']:.3e} "
        f"normal_residual {report['normal_residual']:.3e} area_ratio {report['area_ratio']:.6f}"
    )
    max_deviation, normal_residual = NORMAL_BOUNDS[name]
    assert report["folds"] == 0
    assert report["max_deviation"] < max_deviation
    assert report["normal_residual"] < normal_residual
    # the map moved: the coefficient was not ignored
    assert report["mu_abs_mean"] > 0.05
    assert np.abs(result.points - points).max() > 1e-2 * bbox_diagonal(points)


@pytest.mark.parametrize("name", ["icosphere", "gpp-torus"])
def test_area_constraint_with_varying_mu(request, closed_surfaces, name):
    """Area constraint, non-constant mu on a closed surface: the area is kept to 1e-2."""
    if name == "gpp-torus":
        points, cells = request.getfixturevalue("gpp_torus")
    else:
        points, cells = closed_surfaces[name]
    result = qcfem.lsqc_map(points, cells, mu=smooth_mu(points, cells), constraint="area")
    report = result.report
    print(f"\n{name} area: area_ratio {report['area_ratio']:.6f} folds {report['folds']}")
    assert abs(report["area_ratio"] - 1) < 1e-2
    assert report["folds"] == 0
    assert np.abs(result.points - points).max() > 1e-2 * bbox_diagonal(points)


# ----------------------------------------------------------------------------------------
# the blocked systems


def block_problem(constraint: str, closed: bool) -> LSQCProblem:
    """A solved problem with non-constant mu: a closed torus, or a cylinder with lifted top."""
    if closed:
        points, cells = shapes.torus(24, 12)
        target = None
    else:
        points, cells = shapes.cylinder(24, 6)
        target = points * [1.0, 1.0, 1.5]
    surface = qcfem.create_surface_mesh(points, cells)
    problem = LSQCProblem(surface, constraint=constraint, target=target)
    problem.set_mu(mu_from_input(surface, smooth_mu(points, cells, 0.3)))
    problem.solve()
    return problem


def vector_norm(form) -> tuple[np.ndarray, float]:
    """Assembled vector of a linear form and its Euclidean norm (serial)."""
    b = dolfinx.fem.assemble_vector(dolfinx.fem.form(form)).array
    return b, float(np.linalg.norm(b))


@pytest.mark.parametrize("closed", [True, False], ids=["torus", "cylinder"])
@pytest.mark.parametrize("constraint", CONSTRAINTS)
def test_blocked_system_solution(constraint, closed):
    """The solve satisfies ``A x = b`` and both block equations, assembled independently."""
    problem = block_problem(constraint, closed)
    system = problem.system
    assert system.A.getSize()[0] == system.x.getSize()
    num_v = problem.V.dofmap.index_map.size_global * 3
    num_m = problem.multiplier.function_space.dofmap.index_map.size_global
    assert system.x.getSize() == num_v + num_m
    assert num_m == (problem.V.dofmap.index_map.size_global if constraint == "normal" else 1)

    r = system.b.duplicate()
    system.A.mult(system.x, r)
    r.axpy(-1.0, system.b)
    assert r.norm() / system.b.norm() < 1e-10

    mesh = problem.surface.mesh
    dx = ufl.Measure("dx", domain=mesh, metadata={"quadrature_degree": 1})
    # products of two P1 functions (the constraint blocks) are integrated exactly
    dx2 = ufl.Measure("dx", domain=mesh, metadata={"quadrature_degree": 2})
    N = ufl.CellNormal(mesh)
    x = ufl.SpatialCoordinate(mesh)
    v, m = problem.v, problem.multiplier
    phi = ufl.TestFunction(problem.V)

    # second block row
    if constraint == "normal":
        psi = ufl.TestFunction(m.function_space)
        _, Bv = vector_norm(psi * ufl.dot(v, N) * dx2)
        _, res = vector_norm(psi * ufl.dot(v, N) * dx2 - problem.eps.value * m * psi * dx2)
        assert res < 1e-10 * Bv
        coupling = m * ufl.dot(phi, N) * dx2
    else:
        div_v = dolfinx.fem.assemble_scalar(
            dolfinx.fem.form(ufl.inner(ufl.grad(x), ufl.grad(v)) * dx)
        )
        grad_v = dolfinx.fem.assemble_scalar(
            dolfinx.fem.form(ufl.sqrt(ufl.inner(ufl.grad(v), ufl.grad(v))) * dx)
        )
        assert abs(div_v) < 1e-12 * grad_v
        coupling = m * ufl.inner(ufl.grad(x), ufl.grad(phi)) * dx
    # the displacement is not zero, so the checks above are not empty
    assert np.abs(v.x.array).max() > 1e-2

    # first block row on the non-prescribed dofs: K v + B^T rho + K x = 0
    Kv = qcforms.qc_bilinear(v, phi, problem.mu, problem.kinv, dx)
    Kx = qcforms.qc_bilinear(problem.x, phi, problem.mu, problem.kinv, dx)
    res, _ = vector_norm(Kv + coupling + Kx)
    _, scale = vector_norm(Kv)
    free = ~problem.fixed_input[problem.dof_input]
    assert free.sum() > 0.5 * free.size
    assert np.abs(res.reshape(-1, 3)[free]).max() < 1e-10 * scale
    # and the multiplier matters: without it the residual is not small
    res_no_multiplier, _ = vector_norm(Kv + Kx)
    assert np.abs(res_no_multiplier.reshape(-1, 3)[free]).max() > 1e-6 * scale


def dense_matrix(problem: LSQCProblem) -> np.ndarray:
    """The assembled (serial) system matrix as a dense array."""
    problem.system.assemble()
    indptr, indices, values = problem.system.A.getValuesCSR()
    n = problem.system.A.getSize()[0]
    dense = np.zeros((n, n))
    for i in range(n):
        dense[i, indices[indptr[i] : indptr[i + 1]]] = values[indptr[i] : indptr[i + 1]]
    return dense


def test_normal_system_is_nonsingular():
    """The stabilised normal-constraint matrix ``[[K, B^T], [B, -eps M]]`` is invertible."""
    points, cells = cylinder_fixed_circles()
    problem = LSQCProblem(qcfem.create_surface_mesh(points, cells), constraint="normal")
    singular_values = np.linalg.svd(dense_matrix(problem), compute_uv=False)
    # eps M is ~1e-9 of K here; a genuine zero is ~1e-17
    assert singular_values[-1] > 1e-13 * singular_values[0]


# ----------------------------------------------------------------------------------------
# errors


def test_closed_surface_without_constraint_or_data(closed_surfaces):
    """A closed surface, no constraint, nothing prescribed: InputError asking for a constraint."""
    points, cells = closed_surfaces["torus"]
    with pytest.raises(qcfem.InputError, match=r"choose a constraint \(normal or area\)"):
        qcfem.lsqc_map(points, cells)
    surface = qcfem.create_surface_mesh(points, cells)
    with pytest.raises(qcfem.InputError, match="choose a constraint"):
        LSQCProblem(surface, fixed=np.zeros(points.shape, dtype=bool))


def test_unknown_constraint(closed_surfaces):
    """An unknown constraint name is an InputError listing the valid ones."""
    points, cells = closed_surfaces["torus"]
    with pytest.raises(qcfem.InputError, match="none, normal, area"):
        qcfem.lsqc_map(points, cells, constraint="volume")
