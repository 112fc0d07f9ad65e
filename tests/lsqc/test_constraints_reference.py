"""Both blocked constraint systems against an independent NumPy/SciPy solve.

``doc_reference.constrained_lsqc`` assembles the QC matrix, ``B``, ``M`` and the
area variation per cell from the formulas of ``discrete-formulation.md`` (no
UFL) and solves the blocked system with ``scipy.sparse.linalg.spsolve``.  With
a non-constant ``mu`` on curved irregular surfaces (a closed torus, an open
cylinder with a lifted top) qcfem must agree to 1e-10: both are direct solves
of the same sparse system, so they differ by rounding times its condition
number (measured: below 1e-12), while every formulation error tried below
changes the map by more than 1e-3 of its displacement.

The mu = 0 identity tests of ``test_constraints.py`` cannot see these errors:
the identity satisfies ``B v = 0`` with ``rho = 0`` whatever eps and the
coupling are.
"""

import dataclasses
import functools

import numpy as np
import pytest
from doc_reference import constrained_lsqc

import qcfem
from qcfem.examples import shapes
from qcfem.geometry.metrics import surface_area
from qcfem.lsqc.problem import LSQCProblem
from qcfem.options import DEFAULT_EPS


def smooth_mu(points: np.ndarray, cells: np.ndarray) -> np.ndarray:
    """A non-constant coefficient, |mu| between 0.1 and 0.35."""
    c = points[cells].mean(axis=1)
    return (0.22 + 0.12 * np.cos(2 * c[:, 0] + c[:, 2])) * np.exp(
        1j * (3 * c[:, 0] - 2 * c[:, 1] + 1.5 * c[:, 2])
    )


def surface(name: str) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    """Points, cells and prescribed positions (None: nothing prescribed)."""
    rng = np.random.default_rng(12)
    if name == "torus":
        points, cells = shapes.torus(16, 8)  # 256 cells, closed
        return points + 0.03 * rng.uniform(-1, 1, points.shape), cells, None
    points, cells = shapes.cylinder(16, 5)  # 160 cells, two boundary circles
    points = points + 0.02 * rng.uniform(-1, 1, points.shape)
    return points, cells, points * [1.0, 1.0, 1.4]


CASES = [(c, s) for c in ("normal", "area") for s in ("torus", "cylinder")]


@dataclasses.dataclass(frozen=True)
class Case:
    """One problem: the reference's inputs and qcfem's result."""

    points: np.ndarray
    cells: np.ndarray
    mu: np.ndarray
    constraint: str
    fixed: np.ndarray
    target: np.ndarray
    eps: float
    result: qcfem.MapResult

    def reference(self, **kwargs) -> tuple[np.ndarray, np.ndarray]:
        """The NumPy/SciPy solution (keyword arguments inject errors)."""
        args = (self.points, self.cells, self.mu, self.constraint, self.fixed, self.target)
        return constrained_lsqc(*args, eps=self.eps, **kwargs)

    def difference(self, f: np.ndarray) -> float:
        """``max |f - f_qcfem|`` over the largest displacement of the qcfem map."""
        image = self.result.points
        return float(np.abs(f - image).max() / np.abs(image - self.points).max())


@functools.cache
def solve(constraint: str, name: str) -> Case:
    """qcfem's solution and the reference data of one case (computed once)."""
    points, cells, target = surface(name)
    mu = smooth_mu(points, cells)
    mesh = qcfem.create_surface_mesh(points, cells)
    assert not mesh.local_flipped.any()  # input order is dolfinx's orientation
    result = qcfem.lsqc_map(mesh, mu=mu, target=target, constraint=constraint)
    fixed = mesh.boundary_vertices
    if target is None:
        # Remark 4.2: the area constraint pins the first vertex of a closed surface
        fixed = np.arange(len(points)) == 0 if constraint == "area" else fixed
        assert result.problem.pinned == (constraint == "area")
        target = points
    eps = DEFAULT_EPS * surface_area(points, cells) / len(cells)
    return Case(points, cells, mu, constraint, fixed, target, eps, result)


def physical_multiplier(problem: LSQCProblem) -> np.ndarray:
    """``rho`` per input vertex (normal) or ``[lambda]`` (area), unscaled."""
    m = problem.multiplier
    if problem.constraint == "area":
        return m.x.array[:1] / np.sqrt(problem.cell_area)
    space = m.function_space
    return problem.surface.gather_vertex_values(space, m.x.array)[:, 0] / problem.cell_area


@pytest.mark.parametrize(("constraint", "name"), CASES)
def test_matches_reference(constraint, name):
    """The map and the multiplier equal the independent solve to 1e-10."""
    case = solve(constraint, name)
    f, multiplier = case.reference()
    assert case.difference(f) < 1e-10
    mine = physical_multiplier(case.result.problem)
    assert np.abs(mine - multiplier).max() < 1e-10 * np.abs(multiplier).max()
    # not empty: the map moved and the multiplier acts
    assert np.abs(case.result.points - case.points).max() > 1e-2
    assert np.abs(multiplier).max() > 0


def test_eps_is_relative_to_mean_cell_area():
    """The absolute eps of the solve is eps * area / cells."""
    case = solve("normal", "torus")
    assert case.result.problem.eps_absolute == pytest.approx(case.eps, rel=1e-12)


#: (constraint, injected error, keyword arguments of the reference or "conj" for mu).
WRONG = [
    ("normal", "paper +eps", dict(eps_sign=+1.0)),
    ("normal", "coupling x 1e-3", dict(coupling=1e-3)),
    ("normal", "mu conjugated", "conj"),
    ("area", "constraint on f", dict(constraint_rhs=False)),
    ("area", "mu conjugated", "conj"),
]


@pytest.mark.parametrize("name", ["torus", "cylinder"])
@pytest.mark.parametrize(("constraint", "error", "kwargs"), WRONG, ids=[w[1] for w in WRONG])
def test_reference_sees_wrong_formulations(constraint, error, kwargs, name):
    """Each formulation error moves the map by more than 1e-3: the 1e-10 check sees it.

    A scaled coupling or a flipped coupling sign in the area system only
    rescales lambda (the constraint is exact, there is no penalty), so they are
    not errors there; the area system is checked for a constraint on ``f``
    instead of ``v = f - x`` (``c.f = 0``) and for a wrong mu frame.
    """
    case = solve(constraint, name)
    if kwargs == "conj":
        f, _ = dataclasses.replace(case, mu=np.conj(case.mu)).reference()
    else:
        f, _ = case.reference(**kwargs)
    difference = case.difference(f)
    print(f"{constraint} {name} {error}: relative difference {difference:.2e}")
    assert difference > 1e-3
