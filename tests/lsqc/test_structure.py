"""Reference structures: native, given angles, equi-angular, valence (Algorithm 5)."""

import json

import numpy as np
import pytest
import scipy.spatial
from doc_reference import native_w2

import qcfem
from qcfem.cli import main
from qcfem.examples import shapes
from qcfem.lsqc.structure import CellFrames, triangle_angles, valence_angles


def test_valence_angles_without_leader():
    """A fan of 5 cells: wishes (2pi/5, pi/2, pi/2) have no strict maximum: shared in proportion."""
    cells = np.array([[0, 1, 2], [0, 2, 3], [0, 3, 4], [0, 4, 5], [0, 5, 1]])
    boundary = np.array([False] + [True] * 5)
    wish = np.array([2 * np.pi / 5, np.pi / 2, np.pi / 2])
    expected = wish * np.pi / wish.sum()
    assert np.allclose(valence_angles(cells, boundary), expected, atol=1e-15, rtol=0)
    # the paper's rule on the boundary wishes 2 pi / 2 = pi there: no leader either
    paper = valence_angles(cells, boundary, paper_boundary=True)
    w = np.array([2 * np.pi / 5, np.pi, np.pi])
    assert np.allclose(paper, w * np.pi / w.sum(), atol=1e-15, rtol=0)


def algorithm5_literal(
    cells: np.ndarray, boundary: np.ndarray, paper_boundary: bool, guard: bool
) -> np.ndarray:
    """Paper Algorithm 5 transcribed line by line (plain loops), for triangles and quads.

    ``guard`` adds qcfem's one departure (see qcfem.lsqc.structure.valence_angles): a
    largest wish of Theta or more is not granted.  On the boundary the wish is
    ``pi / m`` unless ``paper_boundary`` (the paper's ``2 pi / m`` everywhere).
    """
    m = {}
    for T in cells:
        for v in T:
            m[int(v)] = m.get(int(v), 0) + 1  # line 8: number of adjacent elements
    beta = []
    for T in cells:  # line 1
        N_T, Theta = (3, np.pi) if len(T) == 3 else (4, 2 * np.pi)  # lines 2-6
        alpha = []
        for i in range(N_T):  # lines 7-10
            full = 2 * np.pi if paper_boundary or not boundary[T[i]] else np.pi
            alpha.append(full / m[int(T[i])])
        i = max(range(N_T), key=lambda k: alpha[k])  # line 11
        leading = all(alpha[i] > alpha[j] for j in range(N_T) if j != i)  # line 12
        if guard:
            leading = leading and alpha[i] < Theta
        b = [0.0] * N_T
        if leading:
            b[i] = alpha[i]  # line 13
            rest = sum(alpha[k] for k in range(N_T) if k != i)
            for j in range(N_T):  # lines 14-16
                if j != i:
                    b[j] = alpha[j] * (Theta - alpha[i]) / rest
        else:
            total = sum(alpha)
            for j in range(N_T):  # lines 18-20
                b[j] = alpha[j] * Theta / total
        beta.append(b)
    return np.array(beta)


def random_sphere(n: int = 120, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """The convex hull of random points on the unit sphere, outward oriented (closed,
    irregular: valences from 3 to about 9)."""
    rng = np.random.default_rng(seed)
    points = rng.normal(size=(n, 3))
    points /= np.linalg.norm(points, axis=1, keepdims=True)
    cells = scipy.spatial.ConvexHull(points).simplices
    p = points[cells]
    inward = np.einsum("ij,ij->i", np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]), p[:, 0]) < 0
    cells[inward] = cells[inward][:, [1, 0, 2]]
    return points, cells


def random_disc(n: int = 150, seed: int = 1) -> tuple[np.ndarray, np.ndarray]:
    """A Delaunay triangulation of random points in and on the unit square (corners
    included), counterclockwise: open, irregular, with interior vertices and boundary
    vertices in 1 to about 5 cells."""
    rng = np.random.default_rng(seed)
    t = np.concatenate([[0.0], np.sort(rng.uniform(0.05, 0.95, 7))])
    sides = [np.c_[t, 0 * t], np.c_[1 + 0 * t, t], np.c_[1 - t, 1 + 0 * t], np.c_[0 * t, 1 - t]]
    xy = np.concatenate([*sides, rng.uniform(0.05, 0.95, size=(n - 32, 2))])
    cells = scipy.spatial.Delaunay(xy).simplices
    p = xy[cells]
    d1, d2 = p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]
    clockwise = d1[:, 0] * d2[:, 1] - d1[:, 1] * d2[:, 0] < 0
    cells[clockwise] = cells[clockwise][:, [1, 0, 2]]
    return np.c_[xy, np.zeros(n)], cells


@pytest.mark.parametrize("paper_boundary", [False, True])
@pytest.mark.parametrize("name", ["sphere", "disc"])
def test_valence_angles_match_literal_algorithm5(name, paper_boundary):
    """valence_angles and ValenceStructure equal the paper's pseudo-code, in plain loops.

    The closed mesh never triggers qcfem's guard (every vertex has 3 or more cells,
    so every wish is below pi), so there the match is with the unmodified
    pseudo-code; the open mesh has corners and boundary vertices whose wish is pi
    or more, where the guard is needed to keep the reference triangles valid.
    """
    points, cells = random_sphere() if name == "sphere" else random_disc()
    surface = qcfem.create_surface_mesh(points, cells)
    boundary = surface.boundary_vertices
    assert surface.is_closed == (name == "sphere")
    valence = np.bincount(cells.ravel())
    interior = ~boundary
    assert interior.sum() > 50 and len(set(valence[interior])) >= 4  # irregular
    angles = valence_angles(cells, boundary, paper_boundary=paper_boundary)
    literal = algorithm5_literal(cells, boundary, paper_boundary, guard=True)
    assert np.abs(angles - literal).max() < 1e-14
    structure = qcfem.ValenceStructure(paper_boundary=paper_boundary)
    frames = structure.frames(surface)
    assert not surface.local_flipped.any()
    local = literal[surface.cell_input_index]
    assert np.abs(frames.angles - local).max() < 1e-14
    # both branches of line 12 occur
    wish = np.where(boundary & (not paper_boundary), np.pi, 2 * np.pi)[cells] / valence[cells]
    top = np.sort(wish, axis=1)
    assert (top[:, 2] > top[:, 1]).any() and (top[:, 2] == top[:, 1]).any()
    unguarded = algorithm5_literal(cells, boundary, paper_boundary, guard=False)
    if name == "sphere":
        assert wish.max() < np.pi
        assert np.abs(unguarded - literal).max() == 0.0
    else:
        # the guard acts exactly on cells with a wish of pi or more, and keeps them valid
        guarded = np.flatnonzero(np.abs(unguarded - literal).max(axis=1) > 0)
        assert guarded.size > 0
        assert set(guarded) <= set(np.flatnonzero(top[:, 2] >= np.pi))
        assert (unguarded[guarded] <= 0).any(axis=1).all()
    assert (angles > 0).all()
    assert np.allclose(angles.sum(axis=1), np.pi, atol=1e-14, rtol=0)


def test_valence_structure_names():
    """Reports tell the two boundary rules apart."""
    assert qcfem.ValenceStructure().name == "valence"
    assert qcfem.ValenceStructure(paper_boundary=True).name == "valence-paper"


def test_regular_torus_valence_is_equiangular():
    """A torus whose vertices all have 6 cells: Algorithm 5 gives pi/3 everywhere."""
    points, _ = shapes.torus(16, 8)
    i, j = np.meshgrid(np.arange(16), np.arange(8), indexing="xy")
    i, j = i.ravel(), j.ravel()
    v = lambda a, b: (b % 8) * 16 + (a % 16)  # noqa: E731
    cells = np.concatenate(
        [
            np.stack([v(i, j), v(i + 1, j), v(i + 1, j + 1)], 1),
            np.stack([v(i, j), v(i + 1, j + 1), v(i, j + 1)], 1),
        ]
    )
    assert set(np.bincount(cells.ravel())) == {6}
    surface = qcfem.create_surface_mesh(points, cells)
    val = qcfem.ValenceStructure().frames(surface)
    eq = qcfem.EquiangularStructure().frames(surface)
    assert np.abs(val.angles - np.pi / 3).max() < 1e-14
    assert np.abs(val.kinv - eq.kinv).max() < 1e-14


def equilateral_lattice(n: int = 8) -> tuple[np.ndarray, np.ndarray]:
    """A parallelogram of equilateral triangles."""
    i, j = np.meshgrid(np.arange(n + 1), np.arange(n + 1), indexing="xy")
    x = i + 0.5 * j
    y = j * np.sqrt(3) / 2
    points = np.stack([x.ravel(), y.ravel(), np.zeros(x.size)], axis=1)
    v = lambda a, b: b * (n + 1) + a  # noqa: E731
    a, b = np.meshgrid(np.arange(n), np.arange(n), indexing="xy")
    a, b = a.ravel(), b.ravel()
    cells = np.concatenate(
        [
            np.stack([v(a, b), v(a + 1, b), v(a, b + 1)], 1),
            np.stack([v(a + 1, b), v(a + 1, b + 1), v(a, b + 1)], 1),
        ]
    )
    return points, cells


def test_equiangular_on_equilateral_mesh_is_native():
    """On equilateral triangles the equi-angular structure is the native one: identity map."""
    points, cells = equilateral_lattice()
    assert np.abs(triangle_angles(points[cells]) - np.pi / 3).max() < 1e-12
    target = points.copy()
    result = qcfem.lsqc_map(points, cells, structure=qcfem.EquiangularStructure(), target=target)
    assert np.abs(result.points - points).max() < 1e-12
    assert result.report["mu_abs_max"] < 1e-12


def affine_beltrami(physical: np.ndarray, reference: np.ndarray) -> np.ndarray:
    """mu of the affine map of the reference triangle (0, 1, r) onto (0, 1, p).

    ``g(w) = a w + b conj(w)`` with ``g(1) = 1``, ``g(r) = p``: ``a + b = 1``,
    ``a r + b conj(r) = p``, so ``b = (p - r) / (conj(r) - r)``; ``mu = g_zbar / g_z =
    b / a``.  The physical triangle, laid in the plane with its first edge on
    [0, 1] and its normal up, is ``(0, 1, p)``.
    """
    r, p = reference, physical
    b = (p - r) / (np.conj(r) - r)
    return b / (1 - b)


@pytest.mark.parametrize("mesh", ["plane", "cylinder"])
@pytest.mark.parametrize("kind", ["equiangular", "angles"])
def test_identity_mu_is_the_affine_formula(mesh, kind):
    """The identity's mu under a non-native structure is, per cell, the Beltrami
    coefficient of the affine map from the reference triangle onto the cell."""
    rng = np.random.default_rng(9)
    if mesh == "plane":
        points, cells = shapes.rectangle(6, 5, perturb=0.35, seed=4)
    else:
        points, cells = shapes.cylinder(10, 4)
        points = points + 0.03 * rng.uniform(-1, 1, points.shape)
    if kind == "equiangular":
        structure = qcfem.EquiangularStructure()
        reference = np.full(len(cells), np.exp(1j * np.pi / 3))
    else:
        angles = np.pi / 3 + 0.3 * rng.uniform(-1, 1, (len(cells), 3))
        angles *= np.pi / angles.sum(axis=1, keepdims=True)
        structure = qcfem.AngleStructure(angles)
        a0, a1, a2 = angles.T
        reference = np.sin(a1) / np.sin(a2) * np.exp(1j * a0)
    mu = qcfem.beltrami_coefficient(points, cells, image=points, structure=structure)
    expected = affine_beltrami(native_w2(points, cells), reference)
    assert np.abs(expected).min() > 0.01  # far from the native (conformal) case
    assert np.abs(mu - expected).max() < 1e-12


def test_cell_frames_reference_triangle():
    """w2 = (sin a1 / sin a2) exp(i a0); K^-1 maps the reference triangle to (0,0),(1,0),(0,1)."""
    angles = np.array([[0.5, 1.2, np.pi - 1.7]])
    frames = CellFrames.from_angles(angles)
    w2 = frames.w2[0]
    tri = np.array([[0, 0], [1, 0], [w2.real, w2.imag]])
    assert triangle_angles(np.c_[tri, np.zeros(3)][None])[0] == pytest.approx(angles[0])
    kinv = frames.kinv[0]
    assert kinv @ np.array([w2.real, w2.imag]) == pytest.approx([0.0, 1.0])
    assert frames.edge_theta[0] == pytest.approx([np.angle(w2 - 1), np.angle(w2), 0.0])


def test_valence_remeshing_of_icosphere_is_fold_free():
    """Normal-constrained QC Iteration with Algorithm 5 angles on an icosphere (valence 5
    and 6 vertices): no folds, the surface kept, |mu| reduced from its start."""
    points, cells = shapes.icosphere(2)
    result = qcfem.teichmuller_map(
        points, cells, constraint="normal", structure=qcfem.ValenceStructure(), max_iter=40
    )
    r = result.report
    assert r["folds"] == 0
    assert r["max_deviation"] < 1e-2
    assert r["history"][-1]["qc"] < r["history"][0]["qc"]


def test_cli_valence_paper_structure(tmp_path):
    """qcfem map --structure valence-paper uses the paper's boundary rule of Algorithm 5."""
    points, cells = random_disc(60, seed=2)
    qcfem.write_surface(tmp_path / "d.off", points, cells)
    out = {}
    for choice in ("valence", "valence-paper"):
        report = tmp_path / f"{choice}.json"
        args = ["map", str(tmp_path / "d.off"), "-o", str(tmp_path / f"{choice}.off")]
        args += ["--structure", choice, "--method", "lsqc", "--report", str(report), "--quiet"]
        assert main(args) == 0
        out[choice] = json.loads(report.read_text())
    assert out["valence"]["structure"] == "valence"
    assert out["valence-paper"]["structure"] == "valence-paper"
    # the two rules differ on boundary cells, so the LSQC maps differ
    assert out["valence"]["mu_abs_mean"] != pytest.approx(out["valence-paper"]["mu_abs_mean"])
