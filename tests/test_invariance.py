"""Results do not depend on the units or the placement of the input.

A uniform scaling by ``s``, a rotation ``R`` and a translation ``t`` of the
source (and of the prescribed positions) must give the transformed map
``s R f + t``, the same Beltrami coefficient per cell (it is relative to each
cell's first edge, a frame that moves with the cell) and the same
dimensionless report figures, for every constraint and for the QC Iteration.
``K`` is scale-free while the normal constraint's ``B`` and ``M`` scale like
length^2, so an absolute ``eps`` fails this at ``s = 1e-3`` (measured before
the fix: the image left the torus by 8% instead of 0.6%).

Tolerances: the maps of the different scales solve the same dimensionless
linear system (``qcfem.lsqc.problem``, "Units") whose entries differ by rounding
only, so they agree to the conditioning of the system times 1e-16; 1e-8 is far
above that and far below any effect of the units (an absolute eps changes the
normal-constrained map by more than 1e-2 of its displacement between s = 1
and s = 1e-3).
"""

import numpy as np
import pytest

import qcfem
from qcfem.examples import shapes
from qcfem.options import SolverOptions

#: (scale, moved): moved copies are also rotated and translated by ``scale * T0``.
CASES = [(1e-3, False), (1e3, False), (1e-3, True), (1.0, True), (1e3, True)]
T0 = np.array([2.0, -1.0, 3.0])
#: Dimensionless report figures that must not change.
REPORT_KEYS = [
    "mu_abs_mean",
    "mu_abs_max",
    "mu_abs_min",
    "mu_abs_std",
    "min_angle_deg",
    "max_angle_deg",
    "area_ratio",
    "max_deviation",
    "normal_residual",
]


def rotation() -> np.ndarray:
    """A fixed proper rotation of R^3 (about the axis (1, 2, 2)/3 by 0.7 rad)."""
    axis = np.array([1.0, 2.0, 2.0]) / 3.0
    c, s = np.cos(0.7), np.sin(0.7)
    cross = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return c * np.eye(3) + s * cross + (1 - c) * np.outer(axis, axis)


def transform(points: np.ndarray, scale: float, moved: bool) -> np.ndarray:
    """``scale * R x + scale * T0`` (``R`` and ``T0`` only when moved)."""
    if not moved:
        return scale * points
    return scale * (points @ rotation().T + T0)


def smooth_mu(points: np.ndarray, cells: np.ndarray) -> np.ndarray:
    """A non-constant coefficient (|mu| from 0.1 to 0.3) of the unit-scale source."""
    c = points[cells].mean(axis=1)
    return (0.2 + 0.1 * np.sin(3 * c[:, 2])) * np.exp(1j * (2 * c[:, 0] - 3 * c[:, 1] + c[:, 2]))


def problem_data(name: str) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    """Source points, cells and prescribed positions (None: the source) at unit scale."""
    if name == "cylinder":
        points, cells = shapes.cylinder(16, 5)
        rng = np.random.default_rng(4)
        points = points + 0.02 * rng.uniform(-1, 1, points.shape)
        return points, cells, points * [1.0, 1.0, 1.4]
    points, cells = shapes.torus(20, 10)
    rng = np.random.default_rng(7)
    return points + 0.02 * rng.uniform(-1, 1, points.shape), cells, None


def assert_invariant(ref, res, scale: float, moved: bool) -> None:
    """``res`` is ``ref`` transformed: positions, mu and report figures to 1e-8."""
    expected = transform(ref.points, scale, moved)
    size = scale * np.linalg.norm(np.ptp(ref.points, axis=0))
    assert np.abs(res.points - expected).max() < 1e-8 * size
    assert np.abs(res.mu - ref.mu).max() < 1e-8 * np.abs(ref.mu).max()
    for key in REPORT_KEYS:
        assert res.report[key] == pytest.approx(ref.report[key], rel=1e-8, abs=1e-12), key
    assert res.report["folds"] == ref.report["folds"]
    # QC_mu(f) is quadratic in f on a scale-free reference area: it scales like s^2
    assert res.report["qc_distortion"] == pytest.approx(
        scale**2 * ref.report["qc_distortion"], rel=1e-8
    )


SURFACES = [("cylinder", "none"), ("cylinder", "normal"), ("cylinder", "area")]
SURFACES += [("torus", "normal"), ("torus", "area")]


@pytest.fixture(scope="module", params=SURFACES, ids=["-".join(p) for p in SURFACES])
def lsqc_reference(request):
    """The unit-scale LSQC map of a surface, with its data."""
    name, constraint = request.param
    points, cells, target = problem_data(name)
    mu = smooth_mu(points, cells)
    ref = qcfem.lsqc_map(points, cells, mu=mu, target=target, constraint=constraint)
    return points, cells, target, mu, constraint, ref


@pytest.mark.parametrize(("scale", "moved"), CASES)
def test_lsqc_is_invariant(lsqc_reference, scale, moved):
    """LSQC with a non-constant mu, every constraint: the transformed map, the same mu."""
    points, cells, target, mu, constraint, ref = lsqc_reference
    moved_target = None if target is None else transform(target, scale, moved)
    res = qcfem.lsqc_map(
        transform(points, scale, moved), cells, mu=mu, target=moved_target, constraint=constraint
    )
    # the map really moved, and the normal constraint really acts
    assert np.abs(ref.points - points).max() > 1e-2
    if constraint == "normal":
        assert ref.report["normal_residual"] < 0.5
    assert_invariant(ref, res, scale, moved)


def test_absolute_eps_would_fail():
    """The same problem at s = 1e-3 with eps given in absolute units (eps * s^-2 relative)
    differs by far more than the tolerance: the invariance test can see a units bug."""
    points, cells, _ = problem_data("torus")
    mu = smooth_mu(points, cells)
    ref = qcfem.lsqc_map(points, cells, mu=mu, constraint="normal")
    small = qcfem.lsqc_map(
        1e-3 * points, cells, mu=mu, constraint="normal", solver=SolverOptions(eps=1e-3 * 1e6)
    )
    assert np.abs(1e3 * small.points - ref.points).max() > 1e-3
    assert abs(small.report["normal_residual"] - ref.report["normal_residual"]) > 1e-2


def test_large_closed_mesh_normal_constraint():
    """A torus 50 000 units across (50 units scaled by 1e3), normal constraint: the
    scaled map (before the fix, an absolute eps made MUMPS fail: DIVERGED_PCSETUP_FAILED)."""
    points, cells, _ = problem_data("torus")
    mu = smooth_mu(points, cells)
    ref = qcfem.lsqc_map(points, cells, mu=mu, constraint="normal")
    scale = 1.25e4
    res = qcfem.lsqc_map(scale * points, cells, mu=mu, constraint="normal")
    assert_invariant(ref, res, scale, moved=False)


@pytest.mark.parametrize("constraint", ["none", "normal", "area"])
def test_iteration_is_invariant(constraint):
    """Five QC iterations (tol = 0): the transformed map and the same |mu| at 1e-3 and 1e3."""
    points, cells, target = problem_data("cylinder")
    kw = dict(constraint=constraint, max_iter=5, tol=0.0)
    ref = qcfem.teichmuller_map(points, cells, target=target, **kw)
    assert ref.report["iterations"] == 5
    for scale, moved in [(1e-3, True), (1e3, False)]:
        res = qcfem.teichmuller_map(
            transform(points, scale, moved), cells, target=transform(target, scale, moved), **kw
        )
        assert res.report["iterations"] == 5
        assert_invariant(ref, res, scale, moved)
        # QC / E, what the progress lines show, is scale-free (QC itself scales like s^2)
        relative = [r["qc"] / r["energy"] for r in res.report["history"]]
        ref_relative = [r["qc"] / r["energy"] for r in ref.report["history"]]
        assert relative == pytest.approx(ref_relative, rel=1e-7)
        # the line-search steps (None where no step was taken) are scale-free
        steps = [np.nan if r["step"] is None else r["step"] for r in res.report["history"]]
        ref_steps = [np.nan if r["step"] is None else r["step"] for r in ref.report["history"]]
        assert steps == pytest.approx(ref_steps, rel=1e-8, abs=1e-12, nan_ok=True)


def _cap() -> tuple[np.ndarray, np.ndarray]:
    """The cells of an icosphere above ``z = 0.2``: a disk with a boundary."""
    points, cells = shapes.icosphere(3)
    cells = cells[np.all(points[cells][:, :, 2] > 0.2, axis=1)]
    used, cells = np.unique(cells, return_inverse=True)
    return points[used], cells.reshape(-1, 3)


@pytest.mark.parametrize("offset", [0.0, 1e7])
def test_far_from_the_origin_conformal_is_exact(offset):
    """A unit cap and its conformal image (scaled by 2), both ``offset`` from the origin.

    1e7 from it the positions hold the shape to 1e-9 of its size only, so the map's
    ``|mu|`` is 2e-8 (the data's round-off over the cell heights), not 1e-15.  The
    iteration still stops "exact" after one solve and the summary says "conformal"
    (before: 21 iterations, "converged", "Teichmüller gap 2.04 (far from Teichmüller
    form)").  The round-off allowance does not hide a real distortion: a 1.2 stretch
    at the same offset is not called conformal, nor stopped "exact".
    """
    points, cells = _cap()
    o = offset * np.array([1.0, -0.7, 0.3])
    res = qcfem.teichmuller_map(points + o, cells, target=2.0 * points + o)
    assert res.report["stop_reason"] == "exact" and res.report["iterations"] == 1
    assert res.report["conformal"] is True
    assert "conformal (|mu| max" in res.report.summary("cap", "out")
    assert np.abs(res.points - o - 2.0 * points).max() < (1e-6 if offset else 1e-12)
    stretched = points * np.array([1.2, 1.0, 1.0])
    res = qcfem.teichmuller_map(points + o, cells, target=stretched + o, max_iter=3)
    assert res.report["conformal"] is False and res.report["mu_abs_max"] > 0.05
    assert res.report["stop_reason"] != "exact"
    assert "conformal" not in res.report.summary("cap", "out")


def _graded_square(n: int = 16) -> tuple[np.ndarray, np.ndarray]:
    """A fold-free unit square grid graded towards ``x = 0`` (``x -> x^2``)."""
    u = np.linspace(0.0, 1.0, n + 1)
    x, y = np.meshgrid(u**2, u)
    points = np.column_stack([x.ravel(), y.ravel(), np.zeros(x.size)])
    k = np.arange((n + 1) ** 2).reshape(n + 1, n + 1)
    a, b, c, d = k[:-1, :-1].ravel(), k[:-1, 1:].ravel(), k[1:, 1:].ravel(), k[1:, :-1].ravel()
    return points, np.concatenate([np.column_stack([a, b, c]), np.column_stack([a, c, d])])


@pytest.mark.parametrize(("offset", "tolerance"), [(1e4, 1e-9), (1e8, 1e-6)])
def test_sliding_boundary_remesh_does_not_depend_on_the_position(offset, tolerance):
    """``remesh(..., slide_boundary=True)`` of a unit square moved ``offset`` away.

    The slip penalty's right-hand side holds the positions times the penalty (1e4):
    in absolute coordinates the Krylov method's round-off floor ``100 eps |b|`` grew
    with the offset, and the output moved by 1.8e-6 of the size at 1e4 and by 3.4e-2
    at 1e8 (measured before the problem solved for ``f`` relative to the centre of
    the source's bounding box, :attr:`qcfem.lsqc.problem.LSQCProblem.centre`).  Now
    only the round-off of the shift is left (``eps * 1e8 = 2e-8``).
    """
    points, cells = _graded_square()
    reference = qcfem.remesh(points, cells, slide_boundary=True)
    assert reference.report["weight"] > 0 and not reference.report.unchanged
    o = offset * np.array([1.0, -0.6, 0.3])
    moved = qcfem.remesh(points + o, cells, slide_boundary=True)
    assert moved.report["structure"] == reference.report["structure"]
    assert np.abs((moved.points - o) - reference.points).max() < tolerance
