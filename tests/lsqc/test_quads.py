"""Quadrilateral (Q1) surface meshes through the whole pipeline (paper, Section 4.3).

Conventions: ``docs/conventions.md``, "Quadrilaterals".  Cells are listed
cyclically ``(a, b, c, d)``; dolfinx gets them in tensor order.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

import qcfem
from qcfem.cli import main
from qcfem.errors import InputError, MeshError
from qcfem.lsqc.structure import (
    QUAD_ANGLE_CAP,
    AngleStructure,
    EquiangularStructure,
    NativeStructure,
    ValenceStructure,
    polygon_angles,
    tangential_quadrilateral,
    valence_angles,
)
from qcfem.mesh.io import read_surface, write_surface
from qcfem.options import REMESH_ITERATION


def quad_grid(
    nx: int, ny: int, width: float = 1.0, height: float = 1.0, perturb: float = 0.0, seed: int = 0
) -> tuple[np.ndarray, np.ndarray]:
    """An ``nx`` by ``ny`` grid of quadrilaterals on ``[0, width] x [0, height]`` (z = 0),
    counterclockwise; ``perturb`` moves interior vertices by up to that share of a cell."""
    x, y = np.meshgrid(np.linspace(0, width, nx + 1), np.linspace(0, height, ny + 1))
    points = np.stack([x.ravel(), y.ravel(), np.zeros(x.size)], axis=1)
    if perturb:
        rng = np.random.default_rng(seed)
        inner = (x.ravel() > 0) & (x.ravel() < width) & (y.ravel() > 0) & (y.ravel() < height)
        step = np.array([width / nx, height / ny])
        points[inner, :2] += perturb * step * rng.uniform(-1, 1, (int(inner.sum()), 2))
    i, j = np.meshgrid(np.arange(nx), np.arange(ny))
    i, j = i.ravel(), j.ravel()
    v = lambda a, b: b * (nx + 1) + a  # noqa: E731
    cells = np.stack([v(i, j), v(i + 1, j), v(i + 1, j + 1), v(i, j + 1)], axis=1)
    return points, cells


def rotation(seed: int = 3) -> np.ndarray:
    """A random rotation of R^3 (determinant +1)."""
    q, _ = np.linalg.qr(np.random.default_rng(seed).normal(size=(3, 3)))
    return q * np.sign(np.linalg.det(q))


def plane(z: np.ndarray) -> np.ndarray:
    """Complex numbers as points of the plane z = 0."""
    return np.stack([z.real, z.imag, np.zeros(z.shape)], axis=1)


# -- 1. affine maps and convergence ------------------------------------------------------
@pytest.mark.parametrize("k", [0.3 + 0.2j, -0.55j])
def test_affine_map_on_parallelograms_in_3d(k: complex) -> None:
    """``z -> z + k conj(z)`` on sheared parallelogram cells rotated into R^3: the Beltrami
    coefficient of the map is ``k`` on every cell (first edges along x), and the least-squares
    QC map for it with the map as boundary data is the map, to round-off."""
    points, cells = quad_grid(7, 5, width=1.3, height=0.9)
    shear = np.array([[1.0, 0.45, 0.0], [0.0, 0.8, 0.0], [0.0, 0.0, 1.0]])
    flat = points @ shear.T
    z = flat[:, 0] + 1j * flat[:, 1]
    R = rotation()
    source, image = flat @ R.T, plane(z + k * np.conj(z)) @ R.T
    mu = qcfem.beltrami_coefficient(source, cells, image=image)
    assert np.abs(mu - k).max() < 1e-13
    result = qcfem.lsqc_map(source, cells, mu=mu, target=image)
    size = np.abs(image).max()
    assert np.abs(result.points - image).max() < 1e-13 * size
    assert result.report["folds"] == 0
    assert result.report["qc_distortion"] < 1e-24 * size**2
    # the Teichmuller map of a constant mu is the same affine map
    teich = qcfem.teichmuller_map(source, cells, target=image)
    assert np.abs(np.abs(teich.mu) - abs(k)).max() < 1e-10
    assert np.abs(teich.points - image).max() < 1e-10 * size


def smooth_map(z: np.ndarray) -> np.ndarray:
    """A smooth quasiconformal map of the unit square (``|mu| < 0.4``)."""
    return z + 0.1 * z**2 + 0.15 * np.conj(z) ** 2


def smooth_mu(z: np.ndarray) -> np.ndarray:
    """Its Beltrami coefficient ``f_zbar / f_z`` (against the plane's x axis)."""
    return 0.3 * np.conj(z) / (1.0 + 0.2 * z)


def convergence_error(n: int, seed: int) -> float:
    """Largest vertex error of the LSQC map on a perturbed ``n x n`` quad grid, over the
    image's size, for the exact ``mu`` at each cell's centre moved into its frame."""
    points, cells = quad_grid(n, n, perturb=0.25, seed=seed)
    z = points[:, 0] + 1j * points[:, 1]
    p = z[cells]
    centre = p.mean(axis=1)
    phi = np.angle(p[:, 1] - p[:, 0])  # first edge against the x axis
    mu = smooth_mu(centre) * np.exp(-2j * phi)
    exact = plane(smooth_map(z))
    result = qcfem.lsqc_map(points, cells, mu=mu, target=exact)
    return float(np.abs(result.points - exact).max() / np.abs(exact).max())


def test_smooth_map_converges_on_perturbed_quads() -> None:
    """A smooth QC map (``f = z + 0.1 z^2 + 0.15 conj(z)^2``, boundary data from ``f``) on
    randomly perturbed quadrilateral grids, ``mu`` the exact coefficient at cell centres:
    the largest vertex error falls about like ``h^2`` (each level is a new random grid, so
    the rate scatters about 2).

    Observed (n = 8, 16, 32, 64): relative errors 4.2e-4, 1.3e-4, 4.0e-5, 1.1e-5,
    rates 1.73, 1.64, 1.88 (mean 1.75).  The test runs n = 8, 16, 32.
    """
    errors = np.array([convergence_error(n, seed=n) for n in (8, 16, 32)])
    rates = np.log2(errors[:-1] / errors[1:])
    assert 1e-4 < errors[0] < 1e-3
    assert (rates > 1.4).all(), (errors, rates)
    assert np.log2(errors[0] / errors[-1]) / 2 > 1.6, (errors, rates)


# -- 2. square to rectangle ------------------------------------------------------------
@pytest.mark.parametrize("perturb", [0.0, 0.3])
def test_square_to_rectangle_quads(perturb: float) -> None:
    """Square to 2 x 1 rectangle, boundary fixed by the stretch: the QC Iteration from
    ``mu = 0`` ends at ``|mu| = 1/3`` on every cell and the map is the stretch (the stretch
    is affine, so it lies in the Q1 space even on perturbed cells)."""
    points, cells = quad_grid(8, 8, perturb=perturb, seed=5)
    target = points * [2.0, 1.0, 1.0]
    result = qcfem.teichmuller_map(points, cells, target=target)
    assert np.abs(np.abs(result.mu) - 1.0 / 3.0).max() < 1e-9
    assert np.abs(result.points - target).max() < 1e-9
    assert result.report["folds"] == 0
    assert result.report["cell_type"] == "quadrilateral"
    weighted = qcfem.teichmuller_map(points, cells, target=target, area_weighted=True)
    assert np.abs(np.abs(weighted.mu) - 1.0 / 3.0).max() < 1e-9


# -- reference quadrilaterals --------------------------------------------------------------
def test_tangential_quadrilateral() -> None:
    """The reference quadrilateral of given angles has those angles and an incircle
    (Pitot: opposite sides sum to the same); pi/2 gives the unit square."""
    rng = np.random.default_rng(2)
    a = rng.uniform(0.2, 1.0, (50, 4))
    a *= 2 * np.pi / a.sum(axis=1, keepdims=True)
    a = a[(a < np.pi).all(axis=1)]
    z = tangential_quadrilateral(a)
    assert np.abs(polygon_angles(z) - a).max() < 1e-12
    sides = np.abs(np.roll(z, -1, axis=1) - z)
    assert np.abs(sides[:, 0] + sides[:, 2] - sides[:, 1] - sides[:, 3]).max() < 1e-12
    square = tangential_quadrilateral(np.full((1, 4), np.pi / 2))[0]
    assert np.abs(square - [0, 1, 1 + 1j, 1j]).max() < 1e-15


def test_valence_angles_of_quads_are_valid_everywhere() -> None:
    """Algorithm 5 with angle sum 2 pi on quad meshes with corners, boundary vertices in 1,
    2 or 3 cells and irregular interior vertices, both boundary rules: every angle is in
    (0, cap], every cell sums to 2 pi, so every reference quadrilateral exists."""
    points, cells = quad_grid(4, 3)
    # merge a row into a valence-3 / valence-5 irregularity by collapsing nothing: add a fan
    boundary = np.zeros(points.shape[0], dtype=bool)
    x, y = points[:, 0], points[:, 1]
    boundary[(x == 0) | (x == 1) | (y == 0) | (y == 1)] = True
    rng = np.random.default_rng(0)
    cases = [(cells, boundary)]
    # synthetic valences: random cells over few vertices (wishes of every size)
    fake = rng.integers(0, 12, size=(200, 4))
    fake = fake[np.array([len(set(r)) == 4 for r in fake])]
    cases.append((fake, rng.uniform(size=12) < 0.5))
    for c, b in cases:
        for paper in (False, True):
            a = valence_angles(c, b, paper_boundary=paper)
            assert (a > 0).all() and (a <= QUAD_ANGLE_CAP + 1e-12).all()
            assert np.abs(a.sum(axis=1) - 2 * np.pi).max() < 1e-12
            z = tangential_quadrilateral(a)
            assert np.abs(polygon_angles(z) - a).max() < 1e-10
    # a corner of the square is in one cell: its wish pi is not granted
    a = valence_angles(cells, boundary)
    corner = np.flatnonzero((cells == 0).any(axis=1))[0]
    assert a[corner].max() < np.pi
    # an interior vertex of a regular grid wants pi/2 and a boundary edge vertex pi/2
    inner = np.flatnonzero(~boundary[cells].any(axis=1))
    assert np.abs(a[inner] - np.pi / 2).max() < 1e-15


def test_valence_angles_of_a_closed_quad_mesh_are_the_papers(data_meshes: Path) -> None:
    """On a closed quad mesh (valences 3, 4, 5: every wish below pi) Algorithm 5 with
    angle sum 2 pi is the paper's pseudo-code, unguarded; ValenceStructure's frames carry
    those angles at the cyclic corners."""
    from test_structure import algorithm5_literal

    data = read_surface(data_meshes / "double-torus-quads.off")
    surface = qcfem.create_surface_mesh(data.points, data.cells)
    cells, boundary = surface.source.cells, surface.source.boundary_vertices
    assert set(np.bincount(cells.ravel()).tolist()) == {3, 4, 5}
    angles = valence_angles(cells, boundary)
    literal = algorithm5_literal(cells, boundary, paper_boundary=False, guard=False)
    assert np.abs(angles - literal).max() < 1e-14
    frames = ValenceStructure().frames(surface)
    assert np.abs(frames.angles - angles[surface.cell_input_index]).max() < 1e-12


def test_identity_is_conformal_to_the_native_structure() -> None:
    """The native reference quadrilateral is the (planar) cell itself: the identity map of
    a perturbed grid rotated into R^3 has mu = 0; against squares it does not."""
    points, cells = quad_grid(6, 6, perturb=0.3, seed=1)
    points = points @ rotation(7).T
    mu = qcfem.beltrami_coefficient(points, cells, image=points)
    assert np.abs(mu).max() < 1e-13
    mu_eq = qcfem.beltrami_coefficient(
        points, cells, image=points, structure=EquiangularStructure()
    )
    assert np.abs(mu_eq).max() > 0.05
    # on the regular grid squares are the native structure
    p2, c2 = quad_grid(5, 5)
    assert (
        np.abs(qcfem.beltrami_coefficient(p2, c2, image=p2, structure=EquiangularStructure())).max()
        < 1e-13
    )


def test_angle_structure_of_quads() -> None:
    """User angles of shape (cells, 4): rectangles' angles are pi/2 (the square), and a
    parallelogram grid's own angles give back mu = 0 for the identity (its tangential
    quadrilateral is a rhombus, similar to a cell of a grid of rhombi)."""
    n = 5
    points, cells = quad_grid(n, n)
    shear = np.array([[1.0, 0.5, 0.0], [0.0, np.sqrt(0.75), 0.0], [0.0, 0.0, 1.0]])
    rhombi = points @ shear.T  # unit sides at 60 degrees
    a = np.array([np.pi / 3, 2 * np.pi / 3, np.pi / 3, 2 * np.pi / 3])
    mu = qcfem.beltrami_coefficient(
        rhombi, cells, image=rhombi, structure=AngleStructure(np.tile(a, (len(cells), 1)))
    )
    assert np.abs(mu).max() < 1e-13
    with pytest.raises(InputError, match=r"shape \(25, 4\)"):
        qcfem.beltrami_coefficient(
            rhombi, cells, image=rhombi, structure=AngleStructure(np.ones((25, 3)))
        )
    bad = np.tile(a, (len(cells), 1))
    bad[[3, 7]] = [np.pi, np.pi / 2, np.pi / 4, np.pi / 4]
    with pytest.raises(InputError, match="cells 3, 7 .*2 pi, each below pi"):
        qcfem.beltrami_coefficient(rhombi, cells, image=rhombi, structure=AngleStructure(bad))


def test_nonconvex_cell_is_named() -> None:
    """A non-convex (dart) cell has no native reference quadrilateral: an error naming it."""
    points, cells = quad_grid(3, 3)
    points[5, :2] = [0.62, 0.62]  # vertex (1, 1) pushed beyond the diagonal of cell 0
    with pytest.raises(InputError, match="native reference quadrilaterals of cells 4 are not"):
        qcfem.beltrami_coefficient(points, cells, image=points)


# -- 4. orientation and validation --------------------------------------------------------
def test_reoriented_quads_give_the_same_map() -> None:
    """Cells listed with mixed orientation are reoriented on reading: the map is the same,
    the per-cell mu is the conjugate on reversed cells (the same quaternion)."""
    points, cells = quad_grid(6, 6, perturb=0.25, seed=3)
    z = points[:, 0] + 1j * points[:, 1]
    target = plane(smooth_map(z))
    ref = qcfem.teichmuller_map(points, cells, target=target, max_iter=30)
    flip = np.zeros(len(cells), dtype=bool)
    flip[[0, 4, 11, 20, 35]] = True
    mixed = cells.copy()
    mixed[flip] = mixed[flip][:, [1, 0, 3, 2]]  # (a, b, c, d) -> (b, a, d, c): same first edge
    res = qcfem.teichmuller_map(points, mixed, target=target, max_iter=30)
    assert res.surface.flipped.sum() in (5, 31)
    assert np.abs(res.points - ref.points).max() < 1e-10
    conj = np.where(res.surface.flipped, np.conj(res.mu), res.mu)
    ref_mu = np.where(ref.surface.flipped, np.conj(ref.mu), ref.mu)
    # the first edges of a reversed cell and of its original are the same line, opposite
    # ways: mu (a line-field quantity, exp(-2 i theta)) is the same
    assert np.abs(conj - ref_mu).max() < 1e-9


def test_quad_validation_errors_name_cells() -> None:
    """Bad quadrilateral input is refused naming the cells or vertices."""
    points, cells = quad_grid(3, 2)
    bad = cells.copy()
    bad[4] = [bad[4, 0], bad[4, 1], bad[4, 1], bad[4, 3]]
    with pytest.raises(MeshError, match="cell 4"):
        qcfem.create_surface_mesh(points, bad)
    # a Moebius band of quads is not orientable
    n = 8
    t = np.linspace(0, 2 * np.pi, n, endpoint=False)
    ring = np.stack([np.cos(t), np.sin(t), 0 * t], 1)
    half = t / 2
    up = np.stack([np.cos(half) * np.cos(t), np.cos(half) * np.sin(t), np.sin(half)], 1)
    pts = np.concatenate([ring - 0.2 * up, ring + 0.2 * up])
    i = np.arange(n)
    j = (i + 1) % n
    band = np.stack([i, j, j + n, i + n], 1)
    band[-1] = [n - 1, n, 0, 2 * n - 1]  # the twist: the last cell joins the sides swapped
    with pytest.raises(MeshError, match="orientable"):
        qcfem.create_surface_mesh(pts, band)


def test_mixed_meshes_are_refused_naming_cells(tmp_path: Path) -> None:
    """A file mixing triangles and quadrilaterals is refused, naming the fewer kind's cells."""
    path = tmp_path / "mixed.off"
    path.write_text(
        "OFF\n6 3 0\n0 0 0\n1 0 0\n1 1 0\n0 1 0\n2 0 0\n2 1 0\n4 0 1 2 3\n3 1 4 2\n3 4 5 2\n"
    )
    with pytest.raises(MeshError, match=r"mixes 2 triangles and 1 quadrilateral \(cell 0\)"):
        read_surface(path)
    points = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0], [2, 0, 0], [2, 1, 0]], float)
    with pytest.raises(MeshError, match=r"mixes 2 triangles .*quadrilaterals are cell 0\)"):
        qcfem.create_surface_mesh(points, [[0, 1, 2, 3], [1, 4, 2], [4, 5, 2]])
    assert main(["map", str(path), "-o", str(tmp_path / "out.vtu"), "--quiet"]) == 2


# -- CLI: map on OFF, OBJ, VTU and gmsh -------------------------------------------------------
@pytest.mark.parametrize("suffix", [".off", ".obj", ".vtu"])
def test_cli_map_on_quad_files(tmp_path: Path, suffix: str) -> None:
    """``qcfem map`` on a quadrilateral file: Teichmuller map of square -> rectangle."""
    points, cells = quad_grid(6, 6, perturb=0.2, seed=2)
    src = tmp_path / f"square{suffix}"
    write_surface(src, points, cells)
    tgt = tmp_path / f"rect{suffix}"
    write_surface(tgt, points * [2.0, 1.0, 1.0], cells)
    out = tmp_path / "out.vtu"
    report = tmp_path / "report.json"
    code = main(["map", str(src), "--target", str(tgt), "-o", str(out), "--report", str(report)])
    assert code in (0, None)
    data = json.loads(report.read_text())
    assert data["cell_type"] == "quadrilateral"
    assert data["folds"] == 0
    assert data["mu_abs_max"] == pytest.approx(1 / 3, rel=1e-6)
    back = read_surface(out)
    assert back.cell_type == "quadrilateral"
    assert np.abs(back.points - points * [2.0, 1.0, 1.0]).max() < 1e-8


def test_gmsh_recombined_square(tmp_path: Path) -> None:
    """A gmsh square recombined into quadrilaterals maps like any quad mesh: the LSQC map
    of its own boundary is the identity, its valence-structure Teichmuller map folds nowhere."""
    pytest.importorskip("gmsh")
    from qcfem.examples.gmsh_shapes import surface

    points, cells = surface("square", 0.2, quads=True)
    assert cells.shape[1] == 4
    result = qcfem.lsqc_map(points, cells)
    assert np.abs(result.points - points).max() < 1e-10
    val = qcfem.teichmuller_map(points, cells, structure=ValenceStructure(), max_iter=40)
    assert val.report["folds"] == 0


@pytest.mark.parametrize("suffix", [".off", ".obj", ".vtu", ".msh"])
def test_cli_remesh_on_quad_files(tmp_path: Path, suffix: str) -> None:
    """``qcfem remesh`` on a jittered quad torus in each format: no folds, a smallest angle
    not worse than the input's, quadrilaterals written back in the input's cell order."""
    points, cells = quad_torus(20, 10)
    points = points + 0.03 * np.random.default_rng(2).uniform(-1, 1, points.shape)
    src = tmp_path / f"torus{suffix}"
    write_surface(src, points, cells)
    out, report = tmp_path / "out.vtu", tmp_path / "r.json"
    args = ["remesh", str(src), "-o", str(out), "--report", str(report), "--max-iter", "30"]
    assert main([*args, "--quiet"]) == 0
    data = json.loads(report.read_text())
    assert data["folds"] == 0
    assert data["output_min_angle_deg"] >= data["input_min_angle_deg"]
    back = read_surface(out)
    assert back.cell_type == "quadrilateral" and np.array_equal(back.cells, cells)


def test_cli_map_on_gmsh_recombined_file(tmp_path: Path) -> None:
    """``qcfem map`` on a gmsh ``.msh`` square recombined into quadrilaterals."""
    gmsh = pytest.importorskip("gmsh")
    path = tmp_path / "square.msh"
    gmsh.initialize(interruptible=False)
    try:
        gmsh.option.setNumber("General.Terminal", 0)
        gmsh.model.add("square")
        gmsh.model.occ.addRectangle(0, 0, 0, 1, 1)
        gmsh.model.occ.synchronize()
        gmsh.option.setNumber("Mesh.MeshSizeMax", 0.2)
        gmsh.option.setNumber("Mesh.RecombineAll", 1)
        gmsh.option.setNumber("Mesh.SubdivisionAlgorithm", 1)
        gmsh.model.mesh.generate(2)
        gmsh.write(str(path))
    finally:
        gmsh.finalize()
    data = read_surface(path)
    assert data.cell_type == "quadrilateral"
    report = tmp_path / "r.json"
    args = ["map", str(path), "--structure", "equiangular", "-o", str(tmp_path / "o.vtu")]
    assert main([*args, "--report", str(report), "--quiet"]) == 0
    r = json.loads(report.read_text())
    assert r["cell_type"] == "quadrilateral" and r["folds"] == 0


# -- constraints ----------------------------------------------------------------------------
def quad_torus(n: int = 16, m: int = 8, R: float = 1.0, r: float = 0.4) -> tuple:
    """A torus of ``n x m`` quadrilaterals, outward."""
    u, v = np.meshgrid(2 * np.pi * np.arange(n) / n, 2 * np.pi * np.arange(m) / m)
    u, v = u.ravel(), v.ravel()
    points = np.stack(
        [(R + r * np.cos(v)) * np.cos(u), (R + r * np.cos(v)) * np.sin(u), r * np.sin(v)], 1
    )
    i, j = np.meshgrid(np.arange(n), np.arange(m))
    i, j = i.ravel(), j.ravel()
    idx = lambda a, b: (b % m) * n + (a % n)  # noqa: E731
    cells = np.stack([idx(i, j), idx(i + 1, j), idx(i + 1, j + 1), idx(i, j + 1)], 1)
    return points, cells


@pytest.mark.parametrize("constraint", ["normal", "area"])
def test_constraints_on_a_quad_torus(constraint: str) -> None:
    """Closed quad torus under each constraint: the native LSQC map is the identity (the
    input solves its own Beltrami equation); a squares-structure Teichmuller map folds
    nowhere and keeps what its constraint keeps."""
    points, cells = quad_torus()
    native = qcfem.lsqc_map(points, cells, constraint=constraint)
    assert np.abs(native.points - points).max() < 1e-3 * np.abs(points).max()
    result = qcfem.teichmuller_map(
        points, cells, constraint=constraint, structure=EquiangularStructure(), max_iter=25
    )
    r = result.report
    assert r["folds"] == 0 and r["min_angle_deg"] > 75.0  # cells near squares
    if constraint == "normal":  # stays near the surface (measured 1.5% of its size)
        assert r["max_deviation"] < 0.03
    else:  # keeps the area (measured 1.003) but may leave the surface (6.7%)
        assert abs(r["area_ratio"] - 1.0) < 0.01


# -- 3. remeshing the shared quad meshes ------------------------------------------------------
@pytest.mark.parametrize(
    "name, constraint, max_deviation, improved",
    [
        ("double-torus-quads.off", "normal", 5e-3, 48.0),
        ("double-torus-quads.off", "area", 0.1, 58.0),
        ("torus-with-boundary-quads.off", "normal", 5e-3, 60.0),
    ],
)
def test_remesh_shared_quads(
    shared_meshes: Path, name: str, constraint: str, max_deviation: float, improved: float
) -> None:
    """The shared quad meshes remesh (``structure="auto"``, 60 iterations) without folds,
    with a larger smallest angle than the input's, the input within ``max_deviation``.

    Measured: double-torus-quads (normal) weight 0.5, min angle 46.54 -> 48.53 deg,
    deviation 0.48%; (area, the shape may round off: 10% allowed) weight 1, 46.54 ->
    58.76 deg, deviation 6.1%; torus-with-boundary-quads (normal) weight 1,
    52.11 -> 60.30 deg, deviation 0.30%.
    """
    path = shared_meshes / name
    if not path.exists():
        pytest.skip(f"{name} is not in {shared_meshes}")
    from qcfem.remeshing.driver import remesh

    result = remesh(
        path,
        constraint=constraint,
        iteration=REMESH_ITERATION.replace(max_iter=60),
        max_deviation=max_deviation,
    )
    r = result.report
    assert r["folds"] == 0
    assert r["weight"] > 0  # a remeshed surface, not the input handed back
    assert r["output_min_angle_deg"] >= r["input_min_angle_deg"]
    assert r["output_min_angle_deg"] > improved
    assert r["deviation_input_to_output"] <= max_deviation


def test_blended_quadrilaterals_are_convex() -> None:
    """Blends of a badly shaped cell with a square: convex at every weight (corner blend,
    or the tangential quadrilateral of the blended angles where that blend is not)."""
    from qcfem.lsqc.structure import BlendedStructure, nonconvex

    points, cells = quad_grid(4, 4, perturb=0.45, seed=11)
    surface = qcfem.create_surface_mesh(points, cells)
    native = NativeStructure().local_quadrilaterals(surface)
    for w in np.linspace(0.0, 1.0, 11):
        blend = BlendedStructure(EquiangularStructure(), w)
        z = blend.local_quadrilaterals(surface)
        assert nonconvex(polygon_angles(z)).size == 0
        if w == 0.0:
            assert np.abs(z - native).max() < 1e-15
        blend.frames(surface)  # no error


def test_nonconvex_corner_blend_falls_back_to_angles() -> None:
    """Two convex quadrilaterals whose corner mean is not convex: the blend takes the
    tangential quadrilateral of the mean angles."""
    from qcfem.lsqc.structure import BlendedStructure, ReferenceStructure, nonconvex

    a = np.array([0, 1, -2.0983232 + 2.49885102j, -2.75748817 + 2.50537257j])
    b = np.array([0, 1, -2.2781458 + 0.81484931j, -0.96766179 + 0.34197831j])
    assert nonconvex(polygon_angles(np.stack([a, b]))).size == 0
    assert nonconvex(polygon_angles(0.5 * (a + b)[None])).size == 1

    class Given(ReferenceStructure):
        def local_angles(self, surface):  # pragma: no cover - not used
            raise NotImplementedError

        def local_quadrilaterals(self, surface):
            return b[None].copy()

    surface = qcfem.create_surface_mesh(plane(a), np.array([[0, 1, 2, 3]]))
    z = BlendedStructure(Given(), 0.5).local_quadrilaterals(surface)
    expected = 0.5 * (polygon_angles(a[None]) + polygon_angles(b[None]))
    assert np.abs(polygon_angles(z) - expected).max() < 1e-12


def test_q1_formulas_match_an_independent_computation() -> None:
    """On planar non-parallelogram cells and a non-affine Q1 map, the cell's mu (least-squares
    fit) and QC_mu(f) equal a plain complex-analysis computation: bilinear reference map
    ``W`` of the native quadrilateral, ``F = df/dX (dW/dX)^-1`` at the 2 x 2 Gauss points,
    ``f_z = (F_x - i F_y) / 2``, ``f_zbar = (F_x + i F_y) / 2``,
    ``mu_T = sum w f_zbar conj(f_z) / sum w |f_z|^2`` and
    ``QC = sum w 2 |f_zbar - mu f_z|^2`` with ``w`` the Gauss weight times ``det dW/dX``."""
    points, cells = quad_grid(3, 3, perturb=0.35, seed=8)
    rng = np.random.default_rng(4)
    image = points.copy()
    image[:, :2] += 0.08 * rng.uniform(-1, 1, (len(points), 2))
    mu_given = 0.3 * np.exp(2j * np.pi * rng.uniform(size=len(cells)))
    zs = points[:, 0] + 1j * points[:, 1]
    ws = image[:, 0] + 1j * image[:, 1]
    g = (1 - 1 / np.sqrt(3)) / 2, (1 + 1 / np.sqrt(3)) / 2
    X, Y = np.meshgrid(g, g)
    X, Y = X.ravel(), Y.ravel()
    tensor = cells[:, [0, 1, 3, 2]]  # dolfinx's vertex order

    def d_dX(v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Derivatives along the reference square's axes of the bilinear interpolant."""
        a, b, c, d = (v[tensor[:, k]][:, None] for k in range(4))
        return (b - a) * (1 - Y) + (d - c) * Y, (c - a) * (1 - X) + (d - b) * X

    wx = np.empty((len(cells), 4), complex)
    wy = np.empty_like(wx)
    fx = np.empty_like(wx)
    fy = np.empty_like(wx)
    for c in range(len(cells)):  # plain loops: an independent computation
        # the native reference quadrilateral: the cell in its own frame, p0 -> 0, p1 -> 1
        local = (zs - zs[cells[c, 0]]) / (zs[cells[c, 1]] - zs[cells[c, 0]])
        a, b = d_dX(local)
        wx[c], wy[c] = a[c], b[c]
        a, b = d_dX(ws)
        fx[c], fy[c] = a[c], b[c]
    # K = dW/dX as a real 2 x 2 matrix per point; F = [f_X f_Y] K^-1 in complex form
    det = wx.real * wy.imag - wx.imag * wy.real
    Fx = (fx * wy.imag - fy * wx.imag) / det
    Fy = (-fx * wy.real + fy * wx.real) / det
    f_z, f_zbar = (Fx - 1j * Fy) / 2, (Fx + 1j * Fy) / 2
    weight = 0.25 * det
    mu_fit = (weight * f_zbar * np.conj(f_z)).sum(1) / (weight * np.abs(f_z) ** 2).sum(1)
    qc = (weight * 2 * np.abs(f_zbar - mu_given[:, None] * f_z) ** 2).sum()
    mu = qcfem.beltrami_coefficient(points, cells, image=image)
    assert np.abs(mu - mu_fit).max() < 1e-13
    value = qcfem.qc_distortion(points, cells, image=image, mu=mu_given)
    assert value == pytest.approx(qc, rel=1e-12)
    # the cells are not parallelograms and the map is not affine: mu varies in each cell
    pointwise = f_zbar / f_z
    assert np.abs(pointwise - pointwise.mean(axis=1, keepdims=True)).max() > 1e-2
